"""The generic job names under their first module path, for code that imports them from here.

They live in :mod:`service.jobs.kinds`; the kinds themselves (train, record, evaluate, run) and
their registry are the domain's, in :mod:`service.domain.kinds`.
"""

from service.jobs.kinds import Cancelled, Commit, JobContext, JobKind, KindRegistry, jsonable

__all__ = ["Cancelled", "Commit", "JobContext", "JobKind", "KindRegistry", "jsonable"]
