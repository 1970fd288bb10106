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
import math
import os
import re
import tempfile
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, Field, model_validator
from sqlalchemy.orm import Session

from service.domain.schemas import Model
from service.errors import InvalidInput, PersonaError
from service.jobs.tasks import Commit, JobContext, JobKind, jsonable, register
from service.storage.models import Account

__all__ = ["RunRequest", "MAX_DURATION_S", "VEHICLES_IN_RESULT", "fcd_plot_data", "run_plots"]

MAX_DURATION_S = 3600.0
VEHICLES_IN_RESULT = 200  # the job row stays small; metrics.json holds every vehicle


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
    duration_s: float = Field(gt=0, le=MAX_DURATION_S, description="Measured time [s].")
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


# --- plots: the fleet from the FCD output ---------------------------------------------------

PLOT_FRAMES = 2000  # at most about this many FCD timesteps feed the plots (long runs: thinned)
DEFAULT_VEHICLE_LENGTH_M = 5.0  # SUMO's default passenger length, for vTypes without one


@dataclass(frozen=True)
class RouteAxis:
    """A one-dimensional position along the scenario's ego route (the space of the diagram).

    ``offsets[edge]`` is where the edge starts on the axis; internal (junction) lanes sit
    after the edge they leave (``via_from``). Edges joining the route straight ahead (e.g.
    highway_merge's mainline) are on the axis too; everything else (cross streets, the
    opposite direction) is not. On ring scenarios the axis wraps at ``length_m``.
    """

    offsets: dict[str, float]
    edge_lengths: dict[str, float]
    via_from: dict[str, str]
    length_m: float
    ring: bool
    route: tuple[str, ...]

    def position(self, lane: str, pos: float) -> float:
        """The axis position of ``pos`` metres along ``lane``; NaN off the axis."""
        edge = self.via_from.get(lane)
        if edge is not None:
            base = self.offsets.get(edge)
            return math.nan if base is None else base + self.edge_lengths[edge] + pos
        base = self.offsets.get(lane.rsplit("_", 1)[0])
        return math.nan if base is None else base + pos


def route_axis(info: Any) -> RouteAxis:
    """The :class:`RouteAxis` of a scenario, from its SUMO network file."""
    import xml.etree.ElementTree as ET

    root = ET.parse(info.net_file).getroot()
    lengths: dict[str, float] = {}  # edge id (normal edges) or lane id (internal) -> m
    for edge in root.iter("edge"):
        lanes = edge.findall("lane")
        if not lanes:
            continue
        if edge.get("function") == "internal":
            for lane in lanes:
                lengths[str(lane.get("id"))] = float(lane.get("length", 0.0))
        else:
            lengths[str(edge.get("id"))] = float(lanes[0].get("length", 0.0))
    via: dict[tuple[str, str], float] = {}
    via_from: dict[str, str] = {}
    straight: list[tuple[str, str]] = []
    for conn in root.iter("connection"):
        src, dst, through = str(conn.get("from")), str(conn.get("to")), conn.get("via")
        if src.startswith(":") or src not in lengths or dst not in lengths:
            continue
        if through:
            via_from[through] = src
            via.setdefault((src, dst), lengths.get(through, 0.0))
        if conn.get("dir") == "s":
            straight.append((src, dst))
    route = tuple(e for e in info.ego.route if e in lengths)
    offsets: dict[str, float] = {}
    at = 0.0
    for i, edge in enumerate(route):
        offsets.setdefault(edge, at)
        at += lengths[edge]
        if i + 1 < len(route):
            at += via.get((edge, route[i + 1]), 0.0)
    ring = bool(route) and "ring" in info.tags and (route[-1], route[0]) in via
    if ring:
        at += via[(route[-1], route[0])]
    for _ in range(len(lengths)):  # straight feeders and continuations, as far as they go
        grown = False
        for src, dst in straight:
            if dst in offsets and src not in offsets:
                offsets[src] = offsets[dst] - via.get((src, dst), 0.0) - lengths[src]
                grown = True
            elif src in offsets and dst not in offsets and not ring:
                offsets[dst] = offsets[src] + lengths[src] + via.get((src, dst), 0.0)
                grown = True
        if not grown:
            break
    return RouteAxis(
        offsets=offsets,
        edge_lengths={e: lengths[e] for e in offsets},
        via_from={lane: e for lane, e in via_from.items() if e in offsets},
        length_m=at,
        ring=ring,
        route=route,
    )


def vehicle_lengths(info: Any) -> dict[str, float]:
    """vType id -> length [m] from the scenario's route and additional files."""
    import xml.etree.ElementTree as ET

    out: dict[str, float] = {}
    for path in [*info.route_files, *info.additional_files]:
        for vtype in ET.parse(path).getroot().iter("vType"):
            out[str(vtype.get("id"))] = float(vtype.get("length", DEFAULT_VEHICLE_LENGTH_M))
    return out


def _leaders(
    keys: list[Any], x: np.ndarray, length: np.ndarray, ring_m: float | None
) -> tuple[np.ndarray, np.ndarray]:
    """(bumper-to-bumper gap, leader index) of every vehicle of one timestep; NaN / -1 when
    there is no vehicle ahead on the same lane within the look-ahead. ``keys``: the lane
    group of each vehicle (``("axis", index)`` on the route axis, else the lane id)."""
    from service.sim.traffic import LEADER_LOOKAHEAD

    gap = np.full(len(keys), np.nan)
    leader = np.full(len(keys), -1)
    groups: dict[Any, list[int]] = {}
    for i, key in enumerate(keys):
        groups.setdefault(key, []).append(i)
    for key, members in groups.items():
        if len(members) < 2:
            continue
        idx = np.asarray(members)[np.argsort(x[members], kind="stable")]
        ahead = np.roll(idx, -1)
        g = x[ahead] - length[ahead] - x[idx]
        wraps = ring_m is not None and isinstance(key, tuple)
        if wraps:
            g[-1] += ring_m
        else:
            g[-1] = np.nan  # the first vehicle of an open road has no leader
        ok = np.isfinite(g) & (g <= LEADER_LOOKAHEAD)
        gap[idx[ok]] = g[ok]
        leader[idx[ok]] = ahead[ok]
    return gap, leader


def fcd_plot_data(
    fcd_path: str,
    axis: RouteAxis,
    lengths: dict[str, float],
    controlled_from: dict[str, float],
    *,
    min_interval_s: float = 0.0,
) -> dict[str, Any]:
    """What the run's plots show, read from SUMO's FCD output in one streaming pass.

    ``controlled_from``: controlled vehicle id -> simulation time [s] of its take-over (its
    samples from then on count as controlled). Timesteps closer than ``min_interval_s`` to
    the last kept one are skipped (long runs). Leaders are the nearest vehicle ahead on the
    same lane index along the route axis (on other edges: the same lane), as in the run's
    metrics (bumper-to-bumper gap, 250 m look-ahead); across edges whose lane numbering
    shifts (merges) this is an approximation.

    Returns ``{"space_time": {"t", "position", "speed", "vehicle", "controlled"},
    "groups": {"controlled": {...}, "SUMO-driven": {...}}, "frames": n}`` where each group
    has "speed", "time_headway" and "ttc" lists (headway for v > 0.5 m/s, TTC for closing
    pairs only).
    """
    import xml.etree.ElementTree as ET

    from service.sim.traffic import MIN_HEADWAY_SPEED

    ring_m = axis.length_m if axis.ring else None
    st: dict[str, list[Any]] = {k: [] for k in ("t", "position", "speed", "vehicle", "controlled")}
    groups: dict[str, dict[str, list[float]]] = {
        name: {"speed": [], "time_headway": [], "ttc": []} for name in ("controlled", "SUMO-driven")
    }
    frames = 0
    next_keep = -math.inf
    keep = False
    time = 0.0
    rows: list[tuple[str, str, float, float, float]] = []  # id, lane, pos, speed, length
    root = None
    for event, elem in ET.iterparse(fcd_path, events=("start", "end")):
        if root is None:
            root = elem
        if event == "start":
            if elem.tag == "timestep":
                time = float(elem.get("time", "nan"))
                keep = time >= next_keep - 1e-9
                rows = []
            continue
        if elem.tag == "vehicle":
            if keep:
                rows.append(
                    (
                        str(elem.get("id")),
                        str(elem.get("lane", "")),
                        float(elem.get("pos", "nan")),
                        float(elem.get("speed", "nan")),
                        lengths.get(str(elem.get("type")), DEFAULT_VEHICLE_LENGTH_M),
                    )
                )
        elif elem.tag == "timestep":
            if keep:
                next_keep = time + min_interval_s
                frames += 1
                _frame(time, rows, axis, ring_m, controlled_from, st, groups, MIN_HEADWAY_SPEED)
            root.clear()  # drop every finished timestep: the parse stays O(one timestep)
    return {"space_time": st, "groups": groups, "frames": frames}


def _frame(
    time: float,
    rows: list[tuple[str, str, float, float, float]],
    axis: RouteAxis,
    ring_m: float | None,
    controlled_from: dict[str, float],
    st: dict[str, list[Any]],
    groups: dict[str, dict[str, list[float]]],
    min_headway_speed: float,
) -> None:
    if not rows:
        return
    on_axis = np.array([axis.position(lane, pos) for _, lane, pos, _, _ in rows])
    keys: list[Any] = []
    x = np.empty(len(rows))
    for i, (_, lane, pos, _, _) in enumerate(rows):
        if math.isfinite(on_axis[i]):
            keys.append(("axis", lane.rsplit("_", 1)[-1]))
            x[i] = on_axis[i]
        else:
            keys.append(lane)
            x[i] = pos
    speed = np.array([r[3] for r in rows])
    length = np.array([r[4] for r in rows])
    gap, leader = _leaders(keys, x, length, ring_m)
    ctl = np.array([time >= controlled_from.get(r[0], math.inf) - 1e-9 for r in rows])
    for i, row in enumerate(rows):
        group = groups["controlled" if ctl[i] else "SUMO-driven"]
        v = float(speed[i])
        group["speed"].append(v)
        if leader[i] >= 0:
            g = float(gap[i])
            if v > min_headway_speed:
                group["time_headway"].append(g / v)
            closing = v - float(speed[leader[i]])
            if closing > 1e-9:
                group["ttc"].append(g / closing)
        if math.isfinite(on_axis[i]):
            st["t"].append(time)
            st["position"].append(float(on_axis[i]))
            st["speed"].append(v)
            st["vehicle"].append(row[0])
            st["controlled"].append(bool(ctl[i]))


def run_plots(
    fcd_path: str, scenario: str, metrics: dict[str, Any], vehicles: list[dict[str, Any]]
) -> dict[str, bytes]:
    """``{"space_time.png": ..., "distributions.png": ...}`` of a finished run."""
    from service import plots
    from service.sim.scenarios import get_scenario

    info = get_scenario(scenario)
    axis = route_axis(info)
    # run_traffic measures from one step after the warm-up; controlled_from_s counts from there.
    t0 = float(metrics.get("warmup_s") or 0.0) + float(metrics.get("step_length") or 0.0)
    controlled_from = {
        str(v["id"]): t0 + float(v.get("controlled_from_s") or 0.0) for v in vehicles
    }
    duration = float(metrics.get("duration_s") or 0.0)
    data = fcd_plot_data(
        fcd_path,
        axis,
        vehicle_lengths(info),
        controlled_from,
        min_interval_s=duration / PLOT_FRAMES,
    )
    n = len(vehicles)
    title = f"{scenario}: {n} controlled vehicle{'s' if n != 1 else ''}, seed {metrics.get('seed')}"
    if axis.ring:
        label = f"position along the ring ({axis.length_m:.0f} m) [m]"
    else:
        label = f"position along the route {' → '.join(axis.route)} [m]"
    st = data["space_time"]
    return {
        "space_time.png": plots.run_space_time(
            st["t"],
            st["position"],
            st["speed"],
            st["vehicle"],
            st["controlled"],
            title=f"time–space diagram — {title}",
            position_label=label,
            length_m=axis.length_m,
            ring=axis.ring,
        ),
        "distributions.png": plots.run_distributions(
            data["groups"], title=f"controlled vs SUMO-driven — {title}"
        ),
    }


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
    from service.domain import controllers

    rows = [controllers.get(db, account, cid) for cid in request["controller_ids"]]
    return rows[0].driver_id


def _run(ctx: JobContext, request: dict[str, Any]) -> Commit:
    from service.domain import controllers
    from service.storage.models import Controller

    with ctx.tx() as db:
        blobs: list[bytes] = []
        for cid in request["controller_ids"]:
            row = db.get(Controller, cid)
            if row is None or row.account_id != ctx.account_id:
                raise InvalidInput(f"controller {cid} was deleted before the run started")
            blobs.append(controllers.load_bytes(ctx.blobs, row))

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
            figures = run_plots(fcd_path, request["scenario"], out["metrics"], out["vehicles"])
        except Exception as exc:  # a figure never costs the simulated run
            figures = {}
            ctx.log(f"run plots failed, stored without them: {exc!r}", "warning")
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


register(
    JobKind(
        name="run",
        request_model=RunRequest,
        normalize=_normalize,
        authorize=_authorize,
        run=_run,
    )
)
