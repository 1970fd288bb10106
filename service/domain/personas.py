"""Synthetic personas: demonstrations with a known ground truth.

SUMO drives the ego with a car-following model and parameters the caller
chooses; what it drove is stored like any other demonstration, with the model
and parameters in its metadata so learning can be checked against them.
"""

from __future__ import annotations

import itertools
from typing import Any

import pandas as pd
from pydantic import BaseModel
from sqlalchemy.orm import Session

from service.domain import demo_format, demonstrations, drivers
from service.domain.context import ServiceContext
from service.domain.schemas import PersonaRecord, RecordRequest
from service.errors import InvalidInput, PersonaError
from service.jobs.kinds import Commit, JobContext, JobKind
from service.sim.scenarios import ScenarioInfo, get_scenario
from service.storage.models import Account, Demonstration

# Part of the road ahead of the replayed leader kept free: the check below integrates the
# profile at 0.1 s, SUMO ballistically at the session's step.
ROAD_MARGIN = 0.02


def record_columns(body: PersonaRecord) -> pd.DataFrame:
    from service.sim.persona import record_persona

    check_duration(body)
    columns = record_persona(
        body.scenario,
        model=body.model,
        params=body.params,
        duration=body.duration_s,
        seed=body.seed,
        step_length=body.step_length,
        leader_profile=body.leader_profile,
    )
    return recording_frame(columns)


def recording_frame(columns: dict[str, list]) -> pd.DataFrame:
    """Keep the columns of the demonstration format from a worker's recording."""
    keep = {k: v for k, v in columns.items() if k in demo_format.CANONICAL_ORDER}
    return pd.DataFrame(keep)


def check_duration(body: PersonaRecord) -> None:
    """Refuse a duration the scenario cannot hold, before SUMO starts: past its end time, or,
    on a replay scenario, longer than the replayed leader stays on the road (it leaves the
    network at the road's end; the recording used to fail there)."""
    from service.sim.scenarios import get_scenario

    info = get_scenario(body.scenario)
    if body.leader_profile is not None and info.leader is None:
        raise InvalidInput(f"leader_profile: scenario {info.name!r} has no replayed leader")
    if info.leader is not None:
        _check_leader_road(info, body)
    if body.duration_s > info.end_time:
        raise InvalidInput(
            f"duration_s: {body.duration_s:g} s is longer than scenario {info.name!r} runs "
            f"({info.end_time:g} s)"
        )


def _check_leader_road(info: ScenarioInfo, body: PersonaRecord) -> None:
    from service.sim.scenarios import start_edge
    from service.sim.simulation import default_leader_profile

    assert info.leader is not None
    ego = info.ego
    start = ego.depart_pos + (ego.gap if ego.gap is not None else 25.0) + info.leader.length
    room = (start_edge(info).length - start) * (1.0 - ROAD_MARGIN)
    dt = 0.1
    profile = body.leader_profile
    if profile:
        per_step = body.step_length
        last = len(profile) - 1
        speeds = (profile[min(int(k * dt / per_step), last)] for k in itertools.count())
    else:
        kind = info.leader.default_profile
        speeds = (default_leader_profile(k * dt, kind) for k in itertools.count())
    driven = 0.0
    for k, speed in enumerate(speeds):
        if k * dt >= body.duration_s:
            return
        driven += max(0.0, speed) * dt
        if driven > room:
            raise InvalidInput(
                f"duration_s: the replayed leader leaves {info.name!r}'s "
                f"{start_edge(info).length / 1000:g} km road after about {k * dt:.0f} s with "
                f"this leader profile; record at most that long (asked {body.duration_s:g} s)"
            )


def record(
    services: ServiceContext, account: Account, driver_id: str, body: PersonaRecord
) -> Demonstration:
    with services.tx() as db:
        drivers.get(db, account, driver_id)  # 404 before minutes of simulation
        # And 413 before them when the recording could not be stored.
        quota = demonstrations.Quota.from_settings(services.settings)
        rows = max(1, round(body.duration_s / body.step_length))
        demonstrations.check_quota(db, account, quota, demonstrations=1, rows=rows, stored_bytes=0)
    # A recording is a SUMO like a session: it takes one of the account's places (429 when
    # full) instead of starting outside the limit.
    with services.sessions.reserve(account.id, "persona recording"):
        frame = record_columns(body)
    canonical = demo_format.validate(frame, max_rows=services.settings.max_demonstration_rows)
    meta = {
        "persona": {"model": body.model, "params": body.params},
        "scenario": body.scenario,
        "seed": body.seed,
        "duration_s": body.duration_s,
    }
    with services.tx() as db:
        return demonstrations.store(
            db,
            services.blobs,
            account,
            driver_id,
            canonical,
            source="persona",
            name=body.name or f"{body.model} persona",
            meta=meta,
            quota=quota,
        )


# The record job kind: the same recording in a job process, stored by its commit. --------


def _record_normalize(model: BaseModel) -> dict[str, Any]:
    assert isinstance(model, RecordRequest)
    try:
        get_scenario(model.scenario)
    except PersonaError as exc:
        raise InvalidInput(exc.message) from exc
    return model.model_dump(mode="json")


def _record_authorize(db: Session, account: Account, request: dict[str, Any]) -> str | None:
    return drivers.get(db, account, request["driver_id"]).id


def _record_run(ctx: JobContext, request: dict[str, Any]) -> Commit:
    body = PersonaRecord.model_validate(
        {k: v for k, v in request.items() if k not in ("kind", "driver_id")}
    )
    ctx.progress("simulating", 0.0, message=f"{body.model} for {body.duration_s:g} s")
    frame = record_columns(body)
    canonical = demo_format.validate(frame, max_rows=ctx.settings.max_demonstration_rows)
    ctx.progress("storing", 1.0, message=f"{canonical.rows} rows")

    def commit(db: Session) -> dict[str, Any]:
        account = db.get(Account, ctx.account_id)
        assert account is not None
        demo = demonstrations.store(
            db,
            ctx.blobs,
            account,
            request["driver_id"],
            canonical,
            source="persona",
            name=body.name or f"{body.model} persona",
            meta={
                "persona": {"model": body.model, "params": body.params},
                "scenario": body.scenario,
                "seed": body.seed,
                "duration_s": body.duration_s,
                "job_id": ctx.job_id,
            },
            quota=demonstrations.Quota.from_settings(ctx.settings),
        )
        return {"demonstration_id": demo.id, "demonstration": f"/v1/demonstrations/{demo.id}"}

    return commit


KIND = JobKind(
    name="record",
    request_model=RecordRequest,
    normalize=_record_normalize,
    authorize=_record_authorize,
    run=_record_run,
)
