"""Runs: controllers driving chosen vehicles among SUMO traffic (the ``run`` job kind).

A run is a job: the API validates and queues it (``POST /v1/runs`` or ``POST /v1/jobs`` with
``kind: "run"``), a job process simulates it with :func:`service.sim.traffic.run_traffic`
(libsumo only ever loads there), and the commit stores the artifacts -- SUMO's FCD output
(``fcd.xml``, replayable in sumo-gui and SUMO's tools), ``metrics.json`` (aggregate and every
controlled vehicle) and two PNG plots drawn from the FCD (``space_time.png``: the time–space
diagram with the controlled vehicles highlighted; ``distributions.png``: speed, time headway
and TTC of controlled vs SUMO-driven vehicles) -- together with the job's result, in one
transaction. The result's ``artifacts`` stays ``[fcd_id, metrics_id]``; ``plots`` maps each
plot's name to its download URL (empty if drawing failed: the job log says why).
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from typing import Any

from persona_client.models import RunRequest
from pydantic import BaseModel
from sqlalchemy.orm import Session

from service.domain import controllers
from service.errors import Conflict, InvalidInput, PersonaError
from service.jobs.kinds import Commit, JobContext, JobKind, jsonable
from service.sim.fcd import run_plots
from service.storage.blobs import BlobStore
from service.storage.models import Account, Controller

__all__ = ["RunRequest", "VEHICLES_IN_RESULT"]

VEHICLES_IN_RESULT = 200  # the job row stays small; metrics.json holds every vehicle


# SUMO opens its output with a comment holding the full configuration, i.e. this machine's
# absolute paths; users get the FCD without it (file-system paths are the server's business).
_CONFIG_COMMENT = re.compile(rb"<!--\s*generated on.*?-->", re.DOTALL)


def strip_config_comment(xml: bytes) -> bytes:
    """SUMO output without its leading configuration comment (the rest is byte-identical)."""
    head = xml[:65536]
    match = _CONFIG_COMMENT.search(head)
    if match is None:
        return xml
    note = b"<!-- SUMO FCD output of a Persona run (the job's request holds its configuration) -->"
    return xml[: match.start()] + note + xml[match.end() :]


def _normalize(model: BaseModel) -> dict[str, Any]:
    assert isinstance(model, RunRequest)
    from service.sim.scenarios import get_scenario

    try:
        get_scenario(model.scenario)
    except PersonaError as exc:
        raise InvalidInput(exc.message) from exc
    request = model.model_dump(mode="json")
    # The same controller twice is a legitimate (weighted) assignment: keep the list as given.
    return request


def _authorize(db: Session, account: Account, request: dict[str, Any]) -> str | None:
    rows = [controllers.get(db, account, cid) for cid in request["controller_ids"]]
    return rows[0].driver_id


def _controller_blobs(ctx: JobContext, request: dict[str, Any]) -> list[bytes]:

    with ctx.read() as db:
        blobs: list[bytes] = []
        for cid in request["controller_ids"]:
            row = db.get(Controller, cid)
            if row is None or row.account_id != ctx.account_id:
                raise InvalidInput(f"controller {cid} was deleted before the run started")
            blobs.append(controllers.load_bytes(ctx.blobs, row))
    return blobs


def _simulate(
    ctx: JobContext, request: dict[str, Any], blobs: list[bytes]
) -> tuple[dict[str, Any], bytes, dict[str, bytes]]:
    """The traffic run itself: its output, the FCD file's bytes and the run's figures."""
    from service.sim.traffic import run_traffic  # the job process is the SUMO process

    ctx.progress("simulating", 0.0, message=f"{request['scenario']} for {request['duration_s']} s")
    with tempfile.TemporaryDirectory(prefix="persona-run-") as tmp:
        fcd_path = os.path.join(tmp, "fcd.xml")
        out = run_traffic(
            request["scenario"],
            controllers=blobs,
            count=request.get("count"),
            share=request.get("share"),
            duration_s=float(request["duration_s"]),
            seed=int(request.get("seed") or 0),
            step_length=request.get("step_length"),
            fcd_path=fcd_path,
            fcd_period_s=request.get("fcd_period_s"),
            progress=lambda f: ctx.progress("simulating", f),
        )
        with open(fcd_path, "rb") as fh:
            fcd = strip_config_comment(fh.read())
        ctx.progress("plotting", 1.0, message=f"FCD {len(fcd)} bytes")
        try:
            figures = run_plots(
                fcd_path,
                request["scenario"],
                out["metrics"],
                out["vehicles"],
                controller_ids=list(request["controller_ids"]),
            )
        except Exception as exc:  # a figure never costs the simulated run
            figures = {}
            ctx.log(f"run plots failed, stored without them: {exc!r}", "warning")
    return out, fcd, figures


def _run(ctx: JobContext, request: dict[str, Any]) -> Commit:
    blobs = _controller_blobs(ctx, request)

    out, fcd, figures = _simulate(ctx, request, blobs)
    metrics = jsonable(out["metrics"])
    vehicles = jsonable(out["vehicles"])
    metrics["controller_ids"] = list(request["controller_ids"])
    fcd_sha = ctx.blobs.put(fcd)
    doc = json.dumps({"metrics": metrics, "vehicles": vehicles}, indent=1).encode()
    doc_sha = ctx.blobs.put(doc)
    stored = {name: (ctx.blobs.put(data), len(data)) for name, data in figures.items()}
    ctx.progress("storing", 1.0, message=f"FCD {len(fcd)} bytes, {len(stored)} plots")

    def commit(db: Session) -> dict[str, Any]:
        fcd_row = controllers.add_artifact(
            db,
            account_id=ctx.account_id,
            job_id=ctx.job_id,
            name="fcd.xml",
            media_type="application/xml",
            sha256=fcd_sha,
            size=len(fcd),
        )
        doc_row = controllers.add_artifact(
            db,
            account_id=ctx.account_id,
            job_id=ctx.job_id,
            name="metrics.json",
            media_type="application/json",
            sha256=doc_sha,
            size=len(doc),
        )
        plot_urls = {}
        for name, (sha, size) in stored.items():
            row = controllers.add_artifact(
                db,
                account_id=ctx.account_id,
                job_id=ctx.job_id,
                name=name,
                media_type="image/png",
                sha256=sha,
                size=size,
            )
            plot_urls[name] = f"/v1/artifacts/{row.id}/download"
        return {
            "metrics": metrics,
            "vehicles": vehicles[:VEHICLES_IN_RESULT],
            "vehicles_truncated": len(vehicles) > VEHICLES_IN_RESULT,
            "artifacts": [fcd_row.id, doc_row.id],
            "fcd": f"/v1/artifacts/{fcd_row.id}/download",
            "metrics_json": f"/v1/artifacts/{doc_row.id}/download",
            "plots": plot_urls,
        }

    return commit


def bundle(db: Session, blobs: BlobStore, account: Account, job_id: str) -> bytes:
    """A finished run's replay bundle (:mod:`service.sim.replay`): a zip that opens with
    ``sumo-gui -c bundle.sumocfg``."""
    from service.domain import jobs
    from service.sim.replay import bundle_zip

    job = jobs.get_of_kind(db, account, job_id, "run", "run")
    if job.status != "succeeded":
        raise Conflict(f"run {job_id} is {job.status}: only a succeeded run has a bundle")
    fcd_id, metrics_id = job.result["artifacts"][:2]
    fcd = blobs.get(controllers.get_artifact(db, account, fcd_id).sha256)
    doc = blobs.get(controllers.get_artifact(db, account, metrics_id).sha256)
    report = json.loads(doc)
    metrics = report["metrics"]
    return bundle_zip(
        fcd,
        job.request["scenario"],
        {str(v["id"]) for v in report["vehicles"]},
        step_length=float(metrics.get("step_length") or 0.1),
        extra={"metrics.json": doc},
    )


KIND = JobKind(
    name="run",
    request_model=RunRequest,
    normalize=_normalize,
    authorize=_authorize,
    run=_run,
)
