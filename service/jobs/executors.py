"""Starting the executor ``PERSONA_EXECUTOR`` names. The loop both executors share is
:class:`~service.jobs.slots.SlotExecutor` (in :mod:`service.jobs.slots`, so that the local
and the Ray executor can subclass it without importing this module back)."""

from __future__ import annotations

from service.jobs.slots import (
    CANCEL_POLL_S,
    TICK_S,
    ExecutorHost,
    RunningAttempt,
    SlotExecutor,
)

__all__ = [
    "CANCEL_POLL_S",
    "TICK_S",
    "ExecutorHost",
    "RunningAttempt",
    "SlotExecutor",
    "start_executor",
]


def start_executor(services: ExecutorHost) -> SlotExecutor:
    """The executor ``settings.executor`` names, started; it runs ``services.kinds``."""
    kind = services.settings.executor
    executor: SlotExecutor
    if kind == "local":
        from service.jobs.local import LocalExecutor

        executor = LocalExecutor(services)
    elif kind == "ray":
        from service.jobs.ray_executor import RayExecutor

        executor = RayExecutor(services)
    else:
        raise ValueError(f"no executor for PERSONA_EXECUTOR={kind!r}")
    return executor.start()
