"""Evaluations: controllers against demonstrations of their drivers, in closed loop.

An evaluation is a job (kind ``evaluate``). For every pair (controller, demonstration)
the controller drives behind the recorded leader from the recorded initial state, in
SUMO's ``leader_replay`` scenario (or the same kinematics in numpy), and is compared with
what the driver did: spacing RMSPE, speed RMSE, Kolmogorov–Smirnov distances of the
acceleration and jerk distributions, minimum time to collision. Several controllers at
once make the answer a comparison; the personalisation matrix puts every controller on
every driver's data.

Personalisation win rate: for every pair of drivers (A, B) that both have a controller of
the same algorithm, on A's data A's controller must score better than B's controller.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from typing import Any

import numpy as np
from persona_client.models import EvaluationRequest
from pydantic import BaseModel
from sqlalchemy import select
from sqlalchemy.orm import Session

from service.errors import InvalidInput
from service.jobs.kinds import Commit, JobContext, JobKind, jsonable
from service.storage.models import Account, Artifact, Controller, Demonstration, Driver


def _normalize(model: BaseModel) -> dict[str, Any]:
    assert isinstance(model, EvaluationRequest)
    data = model.model_dump(mode="json")
    data["controller_ids"] = list(dict.fromkeys(model.controller_ids))
    data["demonstration_ids"] = list(dict.fromkeys(model.demonstration_ids))
    return data


def _authorize(db: Session, account: Account, request: dict[str, Any]) -> str | None:
    from service.domain import controllers, demonstrations

    rows = [controllers.get(db, account, c) for c in request["controller_ids"]]
    for demo_id in request["demonstration_ids"]:
        demonstrations.get(db, account, demo_id)
    return rows[0].driver_id


def _label(controller: Controller, driver_names: dict[str, str]) -> str:
    return f"{controller.algorithm}:{driver_names.get(controller.driver_id, controller.driver_id)}"


def on_training_data(controller: Controller, demo_id: str, split: float | None) -> bool:
    """Whether scoring this controller on this demonstration scores it on what it was trained
    on: the demonstration is in its lineage, and the scored part (after ``split``) is not
    beyond the part it trained on (``train_fraction``, the 70/30 protocol)."""
    lineage = controller.lineage or {}
    if demo_id not in (lineage.get("demonstration_ids") or []):
        return False
    train_fraction = lineage.get("train_fraction")
    return not (train_fraction and split and split >= train_fraction)


def training_data_warnings(pairs: list[dict[str, Any]]) -> list[str]:
    """One sentence per controller that was scored on its own training data."""
    seen: dict[str, list[str]] = defaultdict(list)
    for pair in pairs:
        if pair.get("on_training_data"):
            seen[pair["controller_id"]].append(pair["demonstration_id"])
    return [
        f"controller {controller_id} was trained on {', '.join(demos)}: its scores there "
        "measure the fit, not how it drives on data it has not seen"
        for controller_id, demos in seen.items()
    ]


def _rollout(
    mode: str,
    controller: Any,
    leader: np.ndarray,
    v0: float,
    s0: float,
    dt: float,
) -> dict[str, np.ndarray]:
    if mode == "sumo":
        from service.sim.rollout import closed_loop_leader_replay

        run = closed_loop_leader_replay(controller, leader.tolist(), v0=v0, s0=s0, dt=dt)
        run = {k: run[k] for k in ("speed", "gap", "accel", "interventions")}
    else:
        from service.irl import closed_loop

        run = closed_loop(controller, leader, v0=v0, s0=s0, dt=dt)
    n, ended = len(leader), len(run["gap"])
    if ended < n or np.min(run["gap"]) <= 0:
        # A crash ends SUMO's run early (the ego is removed); the crashed car stays where it
        # hit, so the rest of the comparison sees a zero gap and a standing car.
        first = ended if ended < n else int(np.argmax(run["gap"] <= 0))
        for key in ("gap", "speed", "accel"):
            run[key] = np.concatenate([run[key][:first], np.zeros(n - first)])
        run["ended_at_step"] = np.array(first)
    return run


def personalisation(
    scores: dict[tuple[str, str], list[float]],
    controller_driver: dict[str, str],
    controller_algorithm: dict[str, str],
    drivers: list[str],
) -> dict[str, Any]:
    """The matrix of median spacing RMSPE (controller × driver) and the own-controller wins."""
    controllers = list(controller_driver)
    matrix = np.full((len(controllers), len(drivers)), np.nan)
    for i, c in enumerate(controllers):
        for j, d in enumerate(drivers):
            if scores.get((c, d)):
                matrix[i, j] = float(np.median(scores[(c, d)]))
    wins = pairs = 0
    by_algorithm: dict[str, dict[str, int]] = defaultdict(dict)
    for i, c in enumerate(controllers):
        by_algorithm[controller_algorithm[c]].setdefault(controller_driver[c], i)
    win_rates: dict[str, float | None] = {}
    for algorithm, rows in by_algorithm.items():
        algorithm_wins = algorithm_pairs = 0
        for a, row_a in rows.items():
            if a not in drivers:
                continue
            col = drivers.index(a)
            for b, row_b in rows.items():
                if b == a or np.isnan(matrix[row_a, col]) or np.isnan(matrix[row_b, col]):
                    continue
                algorithm_pairs += 1
                algorithm_wins += int(matrix[row_a, col] < matrix[row_b, col])
        pairs += algorithm_pairs
        wins += algorithm_wins
        win_rates[algorithm] = algorithm_wins / algorithm_pairs if algorithm_pairs else None
    return {
        "controllers": controllers,
        "drivers": drivers,
        "spacing_rmspe": matrix.tolist(),
        "pairs": pairs,
        "own_controller_win_rate": wins / pairs if pairs else None,
        "own_controller_win_rate_by_algorithm": win_rates,
    }


@dataclass(frozen=True)
class _Inputs:
    """What an evaluation reads in its one read-only transaction."""

    rows: list[Controller]
    demos: list[Demonstration]
    driver_names: dict[str, str]
    histories: dict[str, str]  # controller id -> sha256 of its training's history.json


def _read_inputs(ctx: JobContext, request: dict[str, Any]) -> _Inputs:
    with ctx.read() as db:
        found_rows = [db.get(Controller, c) for c in request["controller_ids"]]
        found_demos = [db.get(Demonstration, d) for d in request["demonstration_ids"]]
        rows = [r for r in found_rows if r is not None]
        demos = [d for d in found_demos if d is not None]
        if len(rows) < len(found_rows) or len(demos) < len(found_demos):
            raise InvalidInput("a controller or demonstration was deleted before the evaluation")
        driver_ids = {r.driver_id for r in rows} | {d.driver_id for d in demos}
        driver_names = {
            d.id: d.name for d in db.scalars(select(Driver).where(Driver.id.in_(driver_ids)))
        }
        histories = {}
        for row in rows:
            artifact = db.scalar(
                select(Artifact).where(
                    Artifact.job_id == row.job_id, Artifact.name == "history.json"
                )
            )
            if artifact is not None:
                histories[row.id] = artifact.sha256
    return _Inputs(rows=rows, demos=demos, driver_names=driver_names, histories=histories)


def _observed(ctx: JobContext, demo: Demonstration, split: float | None) -> dict[str, np.ndarray]:
    """The scored part of a demonstration: what the driver did after ``split``."""
    from service.domain.demonstrations import read_frame

    frame = read_frame(ctx.blobs, demo)
    if frame["gap"].isna().any():
        raise InvalidInput(
            f"demonstration {demo.id} has rows without a leader; "
            "closed-loop evaluation needs a leader throughout"
        )
    start = int(split * len(frame)) if split else 0
    part = frame.iloc[start:].reset_index(drop=True)
    obs = {k: part[k].to_numpy(float) for k in ("speed", "gap", "leader_speed", "accel")}
    obs["speed"] = np.maximum(obs["speed"], 0.0)
    return obs


def _score_pairs(
    ctx: JobContext, request: dict[str, Any], inputs: _Inputs, labels: dict[str, str]
) -> tuple[list[dict[str, Any]], dict[tuple[str, str], list[float]], dict[str, bytes]]:
    """Every controller on every demonstration: the pairs' metrics, the spacing scores by
    (controller, driver), and a trajectory plot per demonstration (if asked)."""
    from service import plots
    from service.irl.artifact import Controller as Artifact_
    from service.sim import metrics

    loaded = {r.id: Artifact_.from_bytes(ctx.blobs.get(r.sha256)) for r in inputs.rows}
    pairs: list[dict[str, Any]] = []
    scores: dict[tuple[str, str], list[float]] = defaultdict(list)
    figures: dict[str, bytes] = {}
    total = len(inputs.rows) * len(inputs.demos)
    for demo in inputs.demos:
        obs = _observed(ctx, demo, request["split"])
        runs: dict[str, dict[str, np.ndarray]] = {}
        for row in inputs.rows:
            done = len(pairs)
            ctx.progress(
                "closed loop",
                done / max(total, 1),
                done,
                message=f"{labels[row.id]} on {demo.name or demo.id}",
            )
            run = _rollout(
                request["closed_loop"],
                loaded[row.id],
                obs["leader_speed"],
                float(obs["speed"][0]),
                float(obs["gap"][0]),
                demo.dt,
            )
            runs[labels[row.id]] = run
            result = metrics.compare(dt=demo.dt, obs=obs, sim=run)
            result["interventions"] = int(np.asarray(run.get("interventions", 0)))
            if "ended_at_step" in run:
                result["collision"] = True
                result["collision_at_s"] = float(run["ended_at_step"]) * demo.dt
            pairs.append(
                {
                    "controller_id": row.id,
                    "label": labels[row.id],
                    "demonstration_id": demo.id,
                    "driver_id": demo.driver_id,
                    **result,
                    "on_training_data": on_training_data(row, demo.id, request["split"]),
                }
            )
            scores[(row.id, demo.driver_id)].append(result["spacing_rmspe"])
        if request["plots"]:
            t = np.arange(len(obs["speed"])) * demo.dt
            figures[f"trajectories_{demo.id}.png"] = plots.trajectories(
                t,
                obs,
                runs,
                title=f"{inputs.driver_names.get(demo.driver_id, '')} — {demo.name or demo.id}",
            )
    return pairs, scores, figures


def _summary(
    rows: list[Controller], pairs: list[dict[str, Any]], labels: dict[str, str]
) -> dict[str, Any]:
    """Per controller, medians over its own driver's demonstrations (else over all)."""
    summary = {}
    for row in rows:
        own = [p for p in pairs if p["controller_id"] == row.id and p["driver_id"] == row.driver_id]
        mine = own or [p for p in pairs if p["controller_id"] == row.id]
        summary[row.id] = {
            "label": labels[row.id],
            "median_spacing_rmspe": float(np.median([p["spacing_rmspe"] for p in mine])),
            "median_speed_rmse": float(np.median([p["speed_rmse"] for p in mine])),
            "median_accel_ks": float(np.median([p["accel_ks"] for p in mine])),
            "median_jerk_ks": float(np.median([p["jerk_ks"] for p in mine])),
            "min_ttc_s": float(min(p["min_ttc_s"] for p in mine)),
            "collisions": int(sum(p["collision"] for p in mine)),
            "scored_on": "own driver" if own else "other drivers",
            "on_training_data": any(p["on_training_data"] for p in mine),
        }
    return summary


def _summary_figures(
    ctx: JobContext,
    inputs: _Inputs,
    matrix: dict[str, Any],
    labels: dict[str, str],
    drivers: list[str],
) -> dict[str, bytes]:
    """The personalisation matrix, and each controller's training history if it has one."""
    from service import plots

    figures = {
        "personalisation_matrix.png": plots.personalisation_matrix(
            np.asarray(matrix["spacing_rmspe"]),
            [labels[c] for c in matrix["controllers"]],
            [inputs.driver_names.get(d, d) for d in drivers],
            metric="spacing RMSPE",
        )
    }
    for controller_id, sha in inputs.histories.items():
        history = json.loads(ctx.blobs.get(sha))
        if history.get("loss"):
            figures[f"training_{controller_id}.png"] = plots.training_history(
                history["loss"], history.get("theta", []), title=labels[controller_id]
            )
        if history.get("W"):
            figures[f"weights_{controller_id}.png"] = plots.weight_history(
                history["W"], title=f"inner-loop weights — {labels[controller_id]}"
            )
    return figures


def _run(ctx: JobContext, request: dict[str, Any]) -> Commit:
    inputs = _read_inputs(ctx, request)
    labels = {r.id: _label(r, inputs.driver_names) for r in inputs.rows}
    pairs, scores, figures = _score_pairs(ctx, request, inputs, labels)
    drivers = list(dict.fromkeys(d.driver_id for d in inputs.demos))
    matrix = personalisation(
        scores,
        {r.id: r.driver_id for r in inputs.rows},
        {r.id: r.algorithm for r in inputs.rows},
        drivers,
    )
    summary = _summary(inputs.rows, pairs, labels)
    if request["plots"]:
        figures.update(_summary_figures(ctx, inputs, matrix, labels, drivers))
    stored = {name: (ctx.blobs.put(data), len(data)) for name, data in figures.items()}
    report = jsonable(
        {
            "closed_loop": request["closed_loop"],
            "split": request["split"],
            "summary": summary,
            "personalisation": matrix,
            "pairs": pairs,
            "warnings": training_data_warnings(pairs),
        }
    )
    report_bytes = json.dumps(report).encode()
    report_sha = ctx.blobs.put(report_bytes)
    ctx.progress("storing", 1.0, len(pairs), message=f"{len(figures)} plots")
    stored["evaluation.json"] = (report_sha, len(report_bytes))

    def commit(db: Session) -> dict[str, Any]:
        from service.domain import controllers as controllers_domain

        artifacts = {}
        for name, (sha, size) in stored.items():
            row = controllers_domain.add_artifact(
                db,
                account_id=ctx.account_id,
                job_id=ctx.job_id,
                name=name,
                media_type="image/png" if name.endswith(".png") else "application/json",
                sha256=sha,
                size=size,
            )
            artifacts[name] = f"/v1/artifacts/{row.id}/download"
        return {
            **{
                k: report[k]
                for k in ("closed_loop", "split", "summary", "personalisation", "warnings")
            },
            "pairs": report["pairs"][:500],
            "artifacts": artifacts,
        }

    return commit


KIND = JobKind(
    name="evaluate",
    request_model=EvaluationRequest,
    normalize=_normalize,
    authorize=_authorize,
    run=_run,
)
