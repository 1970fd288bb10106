"""Reading a run's SUMO FCD output into the run plots (pure Python + numpy, no libsumo).

The FCD file is read once with ``iterparse``, clearing each finished timestep, and thinned to
about ``PLOT_FRAMES`` timesteps, so long or fine-grained runs stay cheap. Positions are put on
one axis along the scenario's ego route (:class:`RouteAxis`; the ring wraps). Gaps, headways and
times to collision follow the run metrics' rules.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.sim.traffic_metrics import MIN_HEADWAY_SPEED

__all__ = [
    "PLOT_FRAMES",
    "RouteAxis",
    "fcd_plot_data",
    "route_axis",
    "run_plots",
    "vehicle_lengths",
]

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
    from service.sim.control import LEADER_LOOKAHEAD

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
    group_of: dict[str, str] | None = None,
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
    pairs only). With ``group_of`` (controlled vehicle id -> label, e.g. its controller),
    the controlled samples are split into those groups instead of one.
    """
    import xml.etree.ElementTree as ET

    ring_m = axis.length_m if axis.ring else None
    st: dict[str, list[Any]] = {k: [] for k in ("t", "position", "speed", "vehicle", "controlled")}
    labels = list(dict.fromkeys((group_of or {}).values())) or ["controlled"]
    groups: dict[str, dict[str, list[float]]] = {
        name: {"speed": [], "time_headway": [], "ttc": []} for name in [*labels, "SUMO-driven"]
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
                _frame(time, rows, axis, ring_m, controlled_from, st, groups, group_of or {})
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
    group_of: dict[str, str],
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
        name = group_of.get(row[0], "controlled") if ctl[i] else "SUMO-driven"
        group = groups[name]
        v = float(speed[i])
        group["speed"].append(v)
        if leader[i] >= 0:
            g = float(gap[i])
            if v > MIN_HEADWAY_SPEED:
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
    fcd_path: str,
    scenario: str,
    metrics: dict[str, Any],
    vehicles: list[dict[str, Any]],
    controller_ids: list[str] | None = None,
) -> dict[str, bytes]:
    """``{"space_time.png": ..., "distributions.png": ...}`` of a finished run.

    With several distinct controllers, the distributions show one group per controller
    (its vehicles' samples) beside the SUMO-driven vehicles, as an evaluation shows each
    controller beside the driver."""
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
    group_of = None
    if controller_ids and len(set(controller_ids)) > 1:
        group_of = {
            str(v["id"]): controller_ids[int(v.get("controller") or 0) % len(controller_ids)]
            for v in vehicles
        }
    data = fcd_plot_data(
        fcd_path,
        axis,
        vehicle_lengths(info),
        controlled_from,
        min_interval_s=duration / PLOT_FRAMES,
        group_of=group_of,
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
            data["groups"],
            title=f"{'per controller' if group_of else 'controlled'} vs SUMO-driven — {title}",
        ),
    }
