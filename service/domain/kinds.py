"""The job kinds this service runs: the one list, and the request body that names them.

Adding a kind: write its request model (with ``kind: Literal["name"]``) and its
``normalize``/``authorize``/``run`` functions in a domain module, make a
:class:`~service.jobs.kinds.JobKind` of them, and add it to :data:`KINDS` and its model to
:data:`JobRequest`. A test checks that the two lists agree.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any

from pydantic import BaseModel, Field

from service.domain import evaluations, personas, populations, runs, training
from service.domain.evaluations import EvaluationRequest
from service.domain.personas import RecordRequest
from service.domain.populations import PopulationRequest
from service.domain.runs import RunRequest
from service.domain.training import TrainRequest
from service.jobs.kinds import JobKind, KindRegistry

KINDS = KindRegistry([training.KIND, personas.KIND, evaluations.KIND, runs.KIND, populations.KIND])

# ``POST /v1/jobs``: one of the kinds' request models, chosen by the body's ``kind``.
JobRequest = Annotated[
    TrainRequest | RecordRequest | EvaluationRequest | RunRequest | PopulationRequest,
    Field(discriminator="kind"),
]

__all__ = [
    "KINDS",
    "JobRequest",
    "TrainRequest",
    "RecordRequest",
    "EvaluationRequest",
    "RunRequest",
    "PopulationRequest",
    "get_kind",
    "kinds",
    "parse_request",
]


def kinds() -> list[str]:
    return KINDS.names()


def get_kind(name: str) -> JobKind:
    return KINDS.get(name)


def parse_request(body: Mapping[str, Any] | BaseModel) -> tuple[JobKind, dict[str, Any]]:
    return KINDS.parse(body)
