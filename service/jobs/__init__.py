"""Background jobs: the database queue (:mod:`.queue`), job kinds (:mod:`.tasks`), the
attempt runner (:mod:`.worker`) and the executors (:mod:`.local`, :mod:`.ray_executor`)."""
