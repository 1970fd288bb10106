"""Background jobs, generic over their kinds: the database queue (:mod:`.queue`), what a
kind must provide (:mod:`.kinds`), the attempt runner (:mod:`.worker`) and the executors
(:mod:`.slots`, :mod:`.local`, :mod:`.ray_executor`). The kinds themselves are the domain's
(``service.domain.kinds``); nothing here imports ``service.domain``."""
