"""Synthetic personas: demonstrations with a known ground truth.

SUMO drives the ego with a car-following model and parameters the caller
chooses; what it drove is stored like any other demonstration, with the model
and parameters in its metadata so learning can be checked against them.
"""

from __future__ import annotations

import pandas as pd

from service.domain import demo_format, demonstrations, drivers
from service.domain.schemas import PersonaRecord
from service.state import Services
from service.storage.models import Account, Demonstration


def record_columns(body: PersonaRecord) -> pd.DataFrame:
    from service.sim.persona import record_persona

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


def record(
    services: Services, account: Account, driver_id: str, body: PersonaRecord
) -> Demonstration:
    with services.tx() as db:
        drivers.get(db, account, driver_id)  # 404 before minutes of simulation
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
        )
