"""Wire models of the resources: what goes over HTTP. Families per object: ``XCreate`` in,
``XPublic`` out, ``XsPublic(data, count)`` for lists.

Only what the wire itself says lives here (fields, bounds, descriptions); checks that need the
server's knowledge (e.g. the SUMO vType allow-list behind a persona's ``params``) are added by
the service to its subclasses.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import Field, model_validator

from persona_client.models._base import Model

# How many SUMO vType parameters the service accepts in a persona's ``params`` (its allow-list;
# the service checks the keys and values, a test checks this number against the list).
MAX_PERSONA_PARAMS = 43

# Accounts and keys -----------------------------------------------------------------------------


class AccountCreate(Model):
    name: str = Field(min_length=1, max_length=200)


class AccountPublic(Model):
    id: str
    name: str
    is_admin: bool
    created_at: datetime


class AccountCreated(Model):
    account: AccountPublic
    api_key: str = Field(description="Shown once; only its hash is stored.")


class ApiKeyCreated(Model):
    id: str
    account_id: str
    api_key: str


class ApiKeyPublic(Model):
    """A key as listed: never the key itself (only its hash is stored)."""

    id: str
    account_id: str
    prefix: str = Field(description="The key's first characters, to tell keys apart.")
    created_at: datetime
    revoked: bool
    revoked_at: datetime | None


class ApiKeysPublic(Model):
    data: list[ApiKeyPublic]
    count: int


class WhoAmI(Model):
    account: AccountPublic


# Drivers ---------------------------------------------------------------------------------------


class DriverCreate(Model):
    name: str = Field(min_length=1, max_length=200)
    description: str = Field("", max_length=2000)


class DriverPublic(Model):
    id: str
    name: str
    description: str
    current_controller_id: str | None
    created_at: datetime


class DriversPublic(Model):
    data: list[DriverPublic]
    count: int


# Demonstrations --------------------------------------------------------------------------------


class DemonstrationPublic(Model):
    id: str
    driver_id: str
    name: str
    source: Literal["session", "upload", "persona"]
    sha256: str = Field(description="sha256 of the canonical Parquet bytes.")
    rows: int
    dt: float
    duration_s: float
    columns: list[str]
    stats: dict[str, Any]
    meta: dict[str, Any]
    created_at: datetime


class DemonstrationsPublic(Model):
    data: list[DemonstrationPublic]
    count: int


class DemonstrationFromSession(Model):
    driver_id: str
    name: str = Field("", max_length=200)


class ImportedDriver(Model):
    driver: DriverPublic
    demonstrations: list[DemonstrationPublic]


class ImportResult(Model):
    drivers: list[ImportedDriver]
    count: int = Field(
        description="Number of demonstrations in the file's episodes (new or already stored)."
    )
    new: int = Field(
        0,
        description="How many of them were stored now; the others the driver already had "
        "(the same content, by sha256) and are listed, not copied.",
    )


# Scenarios -------------------------------------------------------------------------------------


class ScenariosPublic(Model):
    data: list[dict[str, Any]]
    count: int


# Sessions --------------------------------------------------------------------------------------


# Steps one message may ask for: at most ~0.3 s of SUMO on the busiest scenario
# (highway_straight runs ~3000 steps/s on one core), so no message holds a worker for long
# and a DELETE waits at most that long for the step in flight.
MAX_STEPS_PER_MESSAGE = 1000
# A replayed leader's speed [m/s]: 0 to its vType's maxSpeed in the replay scenarios.
LeaderSpeed = Annotated[float, Field(ge=0, le=70)]


class EgoOptions(Model):
    """Start values; the scenario's lanes, lane length and the ego's top speed are checked
    before SUMO starts (422 naming the field)."""

    depart_speed: float | None = Field(
        None, ge=0, le=50, description="m/s, up to the ego's top speed"
    )
    depart_lane: int | None = Field(None, ge=0, le=10, description="a lane of the start edge")
    depart_pos: float | None = Field(None, ge=0, le=100_000, description="m along the start edge")
    controller_id: str | None = Field(None, description="A controller that drives the ego.")


class SessionCreate(Model):
    scenario: str
    seed: int | None = Field(None, ge=0, le=2**31 - 1)
    step_length: float | None = Field(None, ge=0.01, le=1.0)
    ego: EgoOptions = Field(default_factory=EgoOptions)
    leader_profile: list[LeaderSpeed] | None = Field(
        None,
        description="Replay scenarios only: leader speed per step, 0-70 m/s.",
        max_length=200_000,
    )
    driver_id: str | None = Field(None, description="Whose driving this session records.")


class StepCommand(Model):
    acceleration: float | None = Field(None, ge=-100, le=100)
    throttle: float | None = Field(None, ge=0, le=1)
    brake: float | None = Field(None, ge=0, le=1)
    lane_change: int | None = Field(None, ge=-1, le=1, description="-1 right, 0 keep, +1 left")
    steps: int = Field(1, ge=1, le=MAX_STEPS_PER_MESSAGE)

    @model_validator(mode="after")
    def _one_control(self) -> StepCommand:
        pedals = self.throttle is not None or self.brake is not None
        if self.acceleration is not None and pedals:
            raise ValueError("give either acceleration or throttle/brake, not both")
        return self

    def to_worker(self) -> dict[str, Any]:
        return self.model_dump(exclude_none=True)


class SessionPublic(Model):
    id: str
    scenario: str
    seed: int | None
    step_length: float
    driver_id: str | None
    created_at: datetime
    last_used_at: datetime
    steps: int
    controller_id: str | None = None
    pid: int | None
    alive: bool
    observation: dict[str, Any] | None


class SessionsPublic(Model):
    data: list[SessionPublic]
    count: int


# Errors ----------------------------------------------------------------------------------------


class FieldError(Model):
    loc: list[str | int] = Field(description="Where: e.g. ['query', 'offset'].")
    msg: str
    type: str


class ErrorBody(Model):
    """Every 4xx answer: a stable code, a message for people, and for invalid input each field
    at fault."""

    error: str = Field(description="A stable code, e.g. invalid_input, not_found.")
    detail: str = Field(description="What was wrong, in words.")
    errors: list[FieldError] | None = Field(
        None, description="invalid_input from request validation: each field at fault."
    )


class PersonaRecord(Model):
    """A synthetic persona: SUMO's own car-following model drives the ego."""

    scenario: str = "leader_replay"
    model: Literal["IDM", "Krauss", "ACC", "EIDM"] = "IDM"
    params: dict[str, Any] = Field(
        default_factory=dict,
        description="SUMO vType car-following parameters from a fixed allow-list, each a number "
        "within SUMO's range, e.g. tau (time headway T, 0.1-10 s), accel (0.1-10 m/s²), decel "
        "(0.1-10 m/s²), minGap (0-20 m), maxSpeed (1-70 m/s), delta (1-10); aliases T, a, b, "
        "s0, v0.",
        max_length=MAX_PERSONA_PARAMS,
    )
    duration_s: float = Field(
        120.0,
        gt=0,
        le=7200,
        description="At most the scenario's end_time; on leader_replay also as long as the "
        "replayed leader stays on the 20 km road (about 2450 s with the default profile).",
    )
    seed: int = Field(0, ge=0, le=2**31 - 1)
    step_length: float = Field(0.1, ge=0.01, le=1.0)
    leader_profile: list[LeaderSpeed] | None = Field(
        None, description="Leader speed per step, 0-70 m/s.", max_length=200_000
    )
    name: str = Field("", max_length=200)


# Controllers and artifacts -----------------------------------------------------------------------


class ControllerPublic(Model):
    id: str
    driver_id: str
    job_id: str | None
    algorithm: str
    sha256: str
    current: bool = Field(description="Whether this is the controller that drives for its driver.")
    parameters: dict[str, Any] = Field(description="θ by name: {value, unit}.")
    metrics: dict[str, Any]
    lineage: dict[str, Any] = Field(
        description="job, demonstrations, algorithm and config, scenario, SUMO version."
    )
    created_at: datetime


class ControllersPublic(Model):
    data: list[ControllerPublic]
    count: int


class ArtifactPublic(Model):
    id: str
    job_id: str
    name: str
    media_type: str
    sha256: str
    size: int
    created_at: datetime
    download: str


class ArtifactsPublic(Model):
    data: list[ArtifactPublic]
    count: int


# Population models -------------------------------------------------------------------------------


class PopulationPrior(Model):
    """One IDM parameter of a population: the population's centre and the prior's width."""

    centre: float = Field(description="exp of the population mean of the parameter's log [SI].")
    width: float = Field(description="residual_scale: the regression's spread in log units.")


class PopulationPublic(Model):
    id: str = Field(description="pop_... or pop_default (shipped with the service, read-only).")
    name: str
    read_only: bool = Field(description="The shipped default: it cannot be deleted.")
    job_id: str | None
    drivers: int
    samples: int = Field(description="Demonstrations it learned from.")
    prior: dict[str, PopulationPrior] = Field(description="By IDM parameter name.")
    sources: list[str]
    meta: dict[str, Any] = Field(description="Driver and demonstration ids, job, strength.")
    created_at: datetime


class PopulationsPublic(Model):
    data: list[PopulationPublic]
    count: int
