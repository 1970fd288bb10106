"""Wire models of the jobs API: the job as the service shows it, and the request of each kind
(``POST /v1/jobs`` takes any of them, told apart by ``kind``; ``POST /v1/evaluations`` and
``POST /v1/runs`` take their own).

The service checks what needs its data on top of these (known algorithm and config, existing
scenario, ownership of every id) before it queues a job.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import Field, field_serializer, field_validator, model_validator

from persona_client.models._base import Model
from persona_client.models.resources import PersonaRecord

# A population model: the most drivers one job learns from, and how a model is named in a
# train request ("default": the one shipped with the service).
MAX_POPULATION_DRIVERS = 1000
POPULATION_REF = r"^(default|pop_[a-z0-9]{1,36})$"
# A run's longest measured time [s].
MAX_RUN_DURATION_S = 3600.0
# The part of each demonstration an evaluation scores by default: after the first 70 %.
DEFAULT_EVALUATION_SPLIT = 0.7


def _utc(value: datetime | None) -> str | None:
    if value is None:
        return None
    # SQLite hands back naive datetimes; every stored time is UTC.
    if value.tzinfo is None:
        value = value.replace(tzinfo=UTC)
    return value.isoformat()


class JobWorker(Model):
    host: str | None
    pid: int | None


class JobPublic(Model):
    id: str
    kind: str
    status: str = Field(description="queued | running | succeeded | failed | cancelled")
    driver_id: str | None
    progress: float = Field(description="0..1")
    phase: str
    iteration: int
    loss: float | None
    attempts: int
    max_attempts: int
    cancel_requested: bool
    error: str | None
    request: dict[str, Any]
    result: dict[str, Any] = Field(
        description="train: controller_id, controller (link), metrics, artifacts; "
        "record: demonstration_id, demonstration (link); population: population_id, "
        "population (link)"
    )
    worker: JobWorker | None
    links: dict[str, str]
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    heartbeat_at: datetime | None
    lease_expires_at: datetime | None

    @field_serializer("created_at", "started_at", "finished_at", "heartbeat_at", "lease_expires_at")
    def _times(self, value: datetime | None) -> str | None:
        return _utc(value)


class JobsPublic(Model):
    data: list[JobPublic]
    count: int


class JobEventPublic(Model):
    id: int
    job_id: str
    at: datetime
    kind: str = Field(description="status | progress | log")
    data: dict[str, Any]

    @field_serializer("at")
    def _at(self, value: datetime) -> str | None:
        return _utc(value)


# Requests, one model per job kind ----------------------------------------------------------------


class TrainRequest(Model):
    """``POST /v1/jobs`` with ``kind: "train"``: fit a controller to a driver's demonstrations."""

    kind: Literal["train"]
    driver_id: str = Field(description="The driver whose controller is trained.")
    demonstration_ids: list[str] = Field(
        min_length=1,
        max_length=1000,
        description="Demonstrations of that driver to learn from (duplicates count once).",
    )
    algorithm: str = Field(
        "gbirl",
        min_length=1,
        max_length=40,
        description="One of service.irl.ALGORITHMS: gbirl, idm, idm_default, bc.",
    )
    config: dict[str, Any] = Field(
        default_factory=dict,
        description="The algorithm's options, validated by its config model before the job "
        "is queued; the job stores them with the defaults filled in.",
    )
    train_fraction: float | None = Field(
        None,
        gt=0,
        lt=1,
        description="Train on the first fraction of each demonstration only (the 70/30 "
        "protocol: evaluate the rest with an evaluation of split 0.7).",
    )
    population: str | None = Field(
        None,
        max_length=40,
        pattern=POPULATION_REF,
        description="A population model whose prediction for this driver becomes the prior "
        "on GBIRL's IDM intent (reward.intent_prior): 'default' (shipped with the service) or "
        "the id of one of the account's (pop_...). Only with algorithm gbirl, intent idm.",
    )


class PopulationRequest(Model):
    """``POST /v1/populations`` (or ``POST /v1/jobs`` with ``kind: "population"``): learn a
    population model from many of the account's drivers."""

    kind: Literal["population"] = "population"
    name: str | None = Field(
        None, min_length=1, max_length=200, description="Default: 'population of N drivers'."
    )
    driver_ids: list[str] | None = Field(
        None,
        min_length=1,
        max_length=MAX_POPULATION_DRIVERS,
        description="Drivers to learn from (duplicates count once); default: every driver of "
        "the account that has demonstrations. Each of their demonstrations is one sample.",
    )

    @field_validator("name")
    @classmethod
    def _printable(cls, value: str | None) -> str | None:
        # Names end up in tables and terminals: no control characters, not blank.
        if value is not None and (not value.strip() or not value.isprintable()):
            raise ValueError("a name must be printable and not blank")
        return value


class RecordRequest(PersonaRecord):
    """``POST /v1/jobs`` with ``kind: "record"``: record a persona as a background job."""

    kind: Literal["record"]
    driver_id: str = Field(description="The driver the recorded demonstration belongs to.")


class EvaluationRequest(Model):
    """``POST /v1/evaluations`` (or ``POST /v1/jobs`` with ``kind: "evaluate"``)."""

    kind: Literal["evaluate"] = "evaluate"
    controller_ids: list[str] = Field(
        min_length=1,
        max_length=20,
        description="Controllers to score; each drives every demonstration (duplicates count "
        "once).",
    )
    demonstration_ids: list[str] = Field(
        min_length=1,
        max_length=200,
        description="Demonstrations whose recorded leader and driver the controllers are "
        "compared with (duplicates count once).",
    )
    split: float | None = Field(
        DEFAULT_EVALUATION_SPLIT,
        gt=0,
        lt=1,
        description="Score on the part of each demonstration after this fraction (the "
        "70/30 protocol); null scores whole demonstrations (held-out ones).",
    )
    closed_loop: Literal["sumo", "numpy"] = Field(
        "sumo",
        description="Drive behind the recorded leader in SUMO's leader_replay scenario, or "
        "with the same kinematics in numpy.",
    )
    plots: bool = Field(True, description="Store the comparison plots as artifacts.")


class RunRequest(Model):
    """``POST /v1/runs``: which controllers drive which vehicles, where, for how long."""

    kind: Literal["run"] = "run"
    scenario: str = Field(min_length=1, max_length=100, examples=["ring_road"])
    controller_ids: list[str] = Field(
        min_length=1,
        max_length=10,
        description="Controllers assigned round robin to the controlled vehicles.",
    )
    count: int | None = Field(
        None, ge=1, le=1000, description="Drive the first `count` vehicles that appear."
    )
    share: float | None = Field(
        None, gt=0, le=1, description="Drive each appearing vehicle with this probability."
    )
    duration_s: float = Field(gt=0, le=MAX_RUN_DURATION_S, description="Measured time [s].")
    seed: int = Field(0, ge=0, le=2**31 - 1)
    step_length: float | None = Field(None, ge=0.01, le=1.0, description="dt [s]")
    fcd_period_s: float | None = Field(
        None,
        ge=0.01,
        le=60.0,
        description="FCD output period (default: every step up to 10 min of run, then 1 s).",
    )

    @model_validator(mode="after")
    def _one_selection(self) -> RunRequest:
        if (self.count is None) == (self.share is None):
            raise ValueError("give exactly one of count (vehicles) or share (0..1 of the flow)")
        return self


# ``POST /v1/jobs``: one of the kinds' request models, chosen by the body's ``kind``.
JobRequest = Annotated[
    TrainRequest | RecordRequest | EvaluationRequest | RunRequest | PopulationRequest,
    Field(discriminator="kind"),
]
