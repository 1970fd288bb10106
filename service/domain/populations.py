"""Population models: what many of an account's drivers say about a new driver (issue 18).

A population model (:mod:`service.irl.population`) is learned by a job of kind ``population``
from the demonstrations of several of one account's drivers, never another account's, and
stored as a JSON artifact in the blob store. A train job that names one (``population``)
turns the model's prediction for the driver's data into the prior on GBIRL's IDM intent, and
the controller's lineage records which model it was.

One model ships with the service, read-only, as ``pop_default`` (the package data file
:data:`DEFAULT_FILE`); where that file is missing there is no default: it is not listed, and
naming it is refused.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from datetime import UTC, datetime
from functools import lru_cache
from pathlib import Path
from typing import Any

from persona_client.models import PopulationPrior, PopulationPublic, PopulationRequest
from pydantic import BaseModel
from sqlalchemy import select
from sqlalchemy.orm import Session

from service.domain import demonstrations, drivers
from service.domain.ownership import get_owned, page
from service.errors import Conflict, InvalidInput, NotFound
from service.jobs.kinds import Commit, JobContext, JobKind, jsonable
from service.storage.blobs import BlobStore, release_unreferenced
from service.storage.models import Account, Demonstration, Population, new_id, utcnow

log = logging.getLogger("persona.populations")

DEFAULT_ID = "pop_default"
# Read by path, not by importing the IRL library: listing populations stays cheap.
DEFAULT_FILE = Path(__file__).resolve().parents[1] / "irl" / "data" / "population_default.json"
DEFAULT_NAME = "default"


# Reading models: the account's rows, and the shipped default -------------------------------


@dataclass(frozen=True)
class Loaded:
    """A population model read for a train job, with what the controller's lineage names."""

    id: str
    name: str
    created_at: str
    model: Any  # service.irl.population.PopulationModel

    def lineage(self) -> dict[str, Any]:
        return {"id": self.id, "name": self.name, "created_at": self.created_at}


def _parse(data: Any, what: str) -> Any:
    from service.irl.population import PopulationError, PopulationModel

    try:
        if not isinstance(data, dict):
            raise PopulationError("the artifact is not a JSON object")
        return PopulationModel.from_dict(data)
    except PopulationError as exc:
        raise InvalidInput(f"population model {what} is unreadable: {exc}") from exc


@lru_cache(maxsize=4)
def _default_at(path: Path, mtime_ns: int) -> tuple[Any, dict[str, Any]]:
    # Keyed by the file's mtime, so a replaced file is read again.
    data = json.loads(path.read_text())
    return _parse(data, DEFAULT_ID), data


def default_model() -> tuple[Any, dict[str, Any]] | None:
    """The shipped default (model, its JSON), or None where the package has no such file."""
    try:
        mtime = DEFAULT_FILE.stat().st_mtime_ns
    except FileNotFoundError:
        return None
    return _default_at(DEFAULT_FILE, mtime)


def _no_default() -> InvalidInput:
    return InvalidInput(
        "population: this installation ships no default population model; train one "
        "(POST /v1/populations) and name its id"
    )


def _created(meta: dict[str, Any]) -> datetime:
    try:
        return datetime.fromisoformat(str(meta["created"]))
    except (KeyError, ValueError):
        return datetime.fromtimestamp(DEFAULT_FILE.stat().st_mtime, UTC)


def get(db: Session, account: Account, population_id: str) -> Population:
    return get_owned(db, Population, account, population_id, "population model")


def resolve(db: Session, account: Account, ref: str) -> str:
    """The id a train request's ``population`` names; another account's is not found."""
    if ref in ("default", DEFAULT_ID):
        if default_model() is None:
            raise _no_default()
        return DEFAULT_ID
    return get(db, account, ref).id


def load(db: Session, blobs: BlobStore, account_id: str, population_id: str) -> Loaded:
    """The model a train job uses, read in its worker (deleted or unreadable: refused)."""
    if population_id == DEFAULT_ID:
        found = default_model()
        if found is None:
            raise _no_default()
        model, data = found
        created = _created(dict(data.get("meta") or {})).isoformat()
        return Loaded(DEFAULT_ID, DEFAULT_NAME, created, model)
    row = db.get(Population, population_id)
    if row is None or row.account_id != account_id:
        raise InvalidInput(f"population model {population_id} was deleted before training")
    try:
        data = json.loads(blobs.get(row.sha256))
    except (NotFound, ValueError) as exc:
        raise InvalidInput(f"population model {population_id} is unreadable: {exc}") from exc
    created = row.created_at.replace(tzinfo=row.created_at.tzinfo or UTC).isoformat()
    return Loaded(row.id, row.name, created, _parse(data, population_id))


def artifact(db: Session, blobs: BlobStore, account: Account, population_id: str) -> bytes:
    """The model's JSON as stored (the default: its package file)."""
    if population_id == DEFAULT_ID and default_model() is not None:
        return DEFAULT_FILE.read_bytes()
    return blobs.get(get(db, account, population_id).sha256)


def prior_summary(model: Any) -> dict[str, dict[str, float]]:
    """Per IDM parameter: the centre of the prior a new driver's intent gets and its width
    (log units): the population's own IDM and the textbook's widths where its check chose it,
    else the population's mean (exp of its mean log) and the regression's residual spread."""
    import numpy as np

    from service.irl.idm import NAMES, TEXTBOOK_PRIOR

    if model.replaces_textbook:
        centre, width = np.exp(model.pooled.centre), TEXTBOOK_PRIOR.scale
    else:
        centre, width = np.exp(model.intercept), model.residual_scale
    return {
        name: {"centre": float(centre[i]), "width": float(width[i])} for i, name in enumerate(NAMES)
    }


def public(row: Population) -> PopulationPublic:
    meta = dict(row.meta or {})
    return PopulationPublic(
        id=row.id,
        name=row.name,
        read_only=False,
        job_id=row.job_id,
        drivers=row.drivers,
        samples=row.samples,
        prior={k: PopulationPrior(**v) for k, v in (meta.get("prior") or {}).items()},
        sources=[str(s) for s in meta.get("sources") or []],
        meta=meta,
        created_at=row.created_at,
    )


def default_public() -> PopulationPublic | None:
    found = default_model()
    if found is None:
        return None
    model, _ = found
    meta = jsonable(dict(model.meta))
    return PopulationPublic(
        id=DEFAULT_ID,
        name=DEFAULT_NAME,
        read_only=True,
        job_id=None,
        drivers=model.drivers,
        samples=int(meta.get("samples") or len(meta.get("demonstration_ids") or []) or 0),
        prior={k: PopulationPrior(**v) for k, v in prior_summary(model).items()},
        sources=[str(s) for s in meta.get("sources") or []],
        meta={
            **meta,
            "strength": model.strength,
            "pooled": model.pooled.to_dict() if model.pooled is not None else None,
        },
        created_at=_created(meta),
    )


def show(db: Session, account: Account, population_id: str) -> PopulationPublic:
    if population_id == DEFAULT_ID:
        shipped = default_public()
        if shipped is not None:
            return shipped
    return public(get(db, account, population_id))


def list_(
    db: Session, account: Account, *, offset: int = 0, limit: int = 100
) -> tuple[list[PopulationPublic], int]:
    """The shipped default first (where there is one), then the account's, oldest first."""
    try:
        shipped = default_public()
    except InvalidInput as exc:
        # A broken package file must not hide the account's own models; naming it says why.
        log.error("population.default_unreadable %s", exc.message)
        shipped = None
    skip = 1 if shipped is not None else 0
    query = select(Population).where(Population.account_id == account.id)
    rows, count = page(
        db,
        query,
        Population.created_at,
        Population.id,
        offset=max(offset - skip, 0),
        limit=limit - (skip if offset == 0 else 0),
    )
    listed = [public(r) for r in rows]
    if shipped is not None and offset == 0 and limit > 0:
        listed.insert(0, shipped)
    return listed, count + skip


def delete(db: Session, blobs: BlobStore, account: Account, population_id: str) -> None:
    """Delete one of the account's models, and its blob once nothing else has its bytes.
    Train jobs queued with it fail with that reason; controllers keep their lineage."""
    if population_id == DEFAULT_ID and default_model() is not None:
        raise Conflict("pop_default is shipped with the service and read-only")
    row = get(db, account, population_id)
    sha = row.sha256
    db.delete(row)
    release_unreferenced(db, blobs, [sha])


def check_train_request(algorithm: str, given: dict[str, Any], config: Any) -> None:
    """A train request that names a population: GBIRL with the IDM intent, no prior of its
    own (the population's is the prior)."""
    if algorithm != "gbirl":
        raise InvalidInput(
            f"population: a population model is a prior on GBIRL's IDM intent; it needs "
            f"algorithm gbirl, not {algorithm!r}"
        )
    if getattr(config.reward, "intent", None) != "idm":
        raise InvalidInput("population: needs config.reward.intent 'idm' (the prior is on it)")
    reward = given.get("reward")
    if isinstance(reward, dict) and reward.get("intent_prior") is not None:
        raise InvalidInput(
            "population: give either a population or config.reward.intent_prior, not both"
        )


def with_intent_prior(config: dict[str, Any], prior: Any) -> dict[str, Any]:
    """``config`` (a resolved GBIRL config) with ``reward.intent_prior`` set to ``prior``."""
    reward = {**dict(config.get("reward") or {}), "intent_prior": prior.model_dump(mode="json")}
    return {**config, "reward": reward}


# The job kind ---------------------------------------------------------------------------------


def _normalize(model: BaseModel) -> dict[str, Any]:
    assert isinstance(model, PopulationRequest)
    request = model.model_dump(mode="json")
    if model.driver_ids is not None:
        request["driver_ids"] = list(dict.fromkeys(model.driver_ids))
    return request


def _with_demonstrations(db: Session, account: Account, driver_ids: list[str] | None) -> list[str]:
    """The given drivers (each the account's, else 404) that have demonstrations, or every
    such driver of the account, oldest first."""
    for driver_id in driver_ids or []:
        drivers.get(db, account, driver_id)
    query = select(Demonstration.driver_id).where(Demonstration.account_id == account.id)
    if driver_ids is not None:
        query = query.where(Demonstration.driver_id.in_(driver_ids))
    found = set(db.scalars(query.distinct()))
    ordered = driver_ids if driver_ids is not None else sorted(found)
    return [d for d in ordered if d in found]


def _authorize(db: Session, account: Account, request: dict[str, Any]) -> str | None:
    from persona_client.models import MAX_POPULATION_DRIVERS

    found = _with_demonstrations(db, account, request.get("driver_ids"))
    if len(found) > MAX_POPULATION_DRIVERS:
        raise InvalidInput(
            f"the account has {len(found)} drivers with demonstrations; a population learns "
            f"from at most {MAX_POPULATION_DRIVERS}: name them in driver_ids"
        )
    # What the job learns from is decided now and stored: the job's request says it.
    request["driver_ids"] = found
    return None


def _admit(db: Session, account: Account, request: dict[str, Any], settings: Any) -> None:
    needed, found = settings.population_min_drivers, len(request["driver_ids"])
    if found < needed:
        raise InvalidInput(
            f"a population model needs at least {needed} drivers with demonstrations "
            f"(PERSONA_POPULATION_MIN_DRIVERS); found {found}"
        )


def _result(row: Population) -> dict[str, Any]:
    return {
        "population_id": row.id,
        "population": f"/v1/populations/{row.id}",
        "drivers": row.drivers,
        "samples": row.samples,
    }


def _samples(ctx: JobContext, demos: list[Demonstration]) -> tuple[list[Any], list[str], list[Any]]:
    """Samples per demonstration (one per prefix of its first part and one of all of it, an
    IDM calibration each, plus one of the whole recording; a batch of demonstrations at a
    time, progress after each); the ids and episodes of the demonstrations used."""
    from service.irl.population import batched_samples, population_idm_config

    episodes = demonstrations.episodes(ctx.blobs, demos)

    def progress(done: int) -> None:
        message = f"{done}/{len(demos)} demonstrations"
        ctx.progress("samples", done / len(demos), done, message=message)

    found = batched_samples(
        [(demo.driver_id, [ep]) for demo, ep in zip(demos, episodes, strict=True)],
        population_idm_config(),
        progress=progress,
    )
    samples, used, kept = [], [], []
    for demo, episode, got in zip(demos, episodes, found, strict=True):
        if isinstance(got, Exception):
            # One unusable recording (too short, never moving) must not sink the population.
            ctx.log(f"demonstration {demo.id} skipped: {got}", "warning")
            continue
        samples.extend(got)
        used.append(demo.id)
        kept.append(episode)
    return samples, used, kept


def _run(ctx: JobContext, request: dict[str, Any]) -> Commit:
    with ctx.read() as db:
        # A retried job whose model was already committed must not make another.
        existing = db.scalar(select(Population).where(Population.job_id == ctx.job_id))
        if existing is not None:
            found = existing
            return lambda _db: _result(found)
        demos = list(
            db.scalars(
                select(Demonstration)
                .where(
                    Demonstration.account_id == ctx.account_id,
                    Demonstration.driver_id.in_(request["driver_ids"]),
                )
                .order_by(Demonstration.driver_id, Demonstration.created_at, Demonstration.id)
            )
        )
    if not demos:
        raise InvalidInput("the population's drivers have no demonstrations any more")

    from service.irl.population import (
        DEFAULT_CENTRE,
        PopulationError,
        fit_population,
        pooled_centre,
        population_idm_config,
    )

    samples, used, episodes = _samples(ctx, demos)
    driver_ids = sorted({s.driver for s in samples})
    name = request.get("name") or f"population of {len(driver_ids)} drivers"
    meta = {
        "name": name,
        "job_id": ctx.job_id,
        "created": utcnow().isoformat(),
        "driver_ids": driver_ids,
        "demonstration_ids": used,
        "samples": len(samples),
        "sources": [f"{len(used)} demonstrations of {len(driver_ids)} drivers of this account"],
    }
    try:
        pooled = None
        if DEFAULT_CENTRE == "pooled" and episodes:
            ctx.progress("pooled", 1.0, len(samples), message="the population's own centre")
            pooled = pooled_centre(episodes)
        ctx.progress("fit", 1.0, len(samples), message="fitting the population model")
        model = fit_population(samples, population_idm_config(), pooled=pooled, meta=meta)
    except PopulationError as exc:
        raise InvalidInput(str(exc)) from exc
    blob = json.dumps(jsonable(model.to_dict())).encode()
    row_meta = {
        **meta,
        "prior": prior_summary(model),
        "strength": model.strength,
        "pooled": model.pooled.to_dict() if model.pooled is not None else None,
    }

    def commit(db: Session) -> dict[str, Any]:
        # The blob is written inside the transaction that references it (see training).
        row = Population(
            id=new_id("pop"),
            account_id=ctx.account_id,
            job_id=ctx.job_id,
            name=name,
            drivers=len(driver_ids),
            samples=len(samples),
            sha256=ctx.blobs.put(blob),
            meta=row_meta,
        )
        db.add(row)
        db.flush()
        return _result(row)

    return commit


KIND = JobKind(
    name="population",
    request_model=PopulationRequest,
    normalize=_normalize,
    authorize=_authorize,
    run=_run,
    admit=_admit,
)
