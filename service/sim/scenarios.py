"""Scenario metadata (``sumo_scenarios/<name>/scenario.toml``) and locating SUMO.

No SUMO import here: the API process lists scenarios and checks the SUMO installation at start-up
with this module, while libsumo itself is only loaded inside worker processes.
"""

from __future__ import annotations

import importlib.util
import math
import os
import shutil
import sys
import tomllib
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from importlib.resources import files
from pathlib import Path
from typing import Any

from service.errors import InvalidInput, NotFound, SimulationError, SumoNotFound
from service.sim.vehicle import DEFAULT_LIMITS

__all__ = [
    "EdgeInfo",
    "EgoSpec",
    "NetGeometry",
    "net_geometry",
    "check_start",
    "start_edge",
    "LeaderSpec",
    "default_leader_profile",
    "ScenarioInfo",
    "list_scenarios",
    "get_scenario",
    "scenarios_root",
    "find_sumo_binary",
    "check_sumo",
]

SCENARIO_PACKAGE = "sumo_scenarios"
INSTALL_HINT = (
    "install Eclipse SUMO with `pip install eclipse-sumo libsumo` (the service's dependencies) "
    "or set SUMO_HOME to a SUMO installation"
)


@dataclass(frozen=True)
class EgoSpec:
    """Where and how the ego enters (scenario.toml ``[ego]``)."""

    route_id: str
    route: tuple[str, ...]
    type: str = "ego_type"
    depart_lane: int = 0
    depart_pos: float = 0.0
    depart_speed: float = 0.0
    gap: float | None = None
    """Initial bumper-to-bumper gap to the scenario's leader, where there is one."""
    route_repeat: int = 0

    def to_public(self) -> dict[str, Any]:
        return {
            "route": list(self.route),
            "depart_lane": self.depart_lane,
            "depart_pos": self.depart_pos,
            "depart_speed": self.depart_speed,
            "gap": self.gap,
            # A session's ego: the API takes no limits of its own, so every session of the
            # scenario drives with these (a remote Gymnasium environment's action box).
            "limits": DEFAULT_LIMITS.to_dict(),
        }


@dataclass(frozen=True)
class LeaderSpec:
    """The replayed leader of a replay scenario (scenario.toml ``[leader]``)."""

    id: str = "leader"
    route_id: str = "leader_route"
    type: str = "leader_type"
    length: float = 4.5
    default_profile: str = "stop_and_go"

    def to_public(self) -> dict[str, Any]:
        return {"id": self.id, "length": self.length, "default_profile": self.default_profile}


def default_leader_profile(t: float, kind: str = "stop_and_go") -> float:
    """Leader speed [m/s] at time ``t`` [s] for the built-in profiles.

    ``stop_and_go`` (default): a 60 s cycle -- 20 s cruise at 12 m/s, brake at 1.5 m/s² to a
    stop, stand 5 s, accelerate at 1 m/s² back to 12 m/s, cruise. ``sinusoid``: 10 + 4 sin(2πt/40).
    ``constant``: 10 m/s.
    """
    if kind == "sinusoid":
        return 10.0 + 4.0 * math.sin(2.0 * math.pi * t / 40.0)
    if kind == "constant":
        return 10.0
    if kind != "stop_and_go":
        raise SimulationError(f"unknown leader profile {kind!r} (stop_and_go, sinusoid, constant)")
    vc, dec, acc, cruise, stand = 12.0, 1.5, 1.0, 20.0, 5.0
    t_dec, t_acc = vc / dec, vc / acc
    period = cruise + t_dec + stand + t_acc
    p = t % period
    if p < cruise:
        return vc
    p -= cruise
    if p < t_dec:
        return vc - dec * p
    p -= t_dec
    if p < stand:
        return 0.0
    p -= stand
    return min(vc, acc * p)


@dataclass(frozen=True)
class ScenarioInfo:
    """One scenario's metadata, parsed from its ``scenario.toml``."""

    name: str
    description: str
    path: Path
    net: str
    routes: tuple[str, ...]
    ego: EgoSpec
    step_length: float = 0.1
    seed: int = 42
    warmup: float = 0.0
    end_time: float = 3600.0
    lanes: int = 1
    length_m: float | None = None
    tags: tuple[str, ...] = ()
    background: dict[str, Any] = field(default_factory=dict)
    leader: LeaderSpec | None = None
    additional: tuple[str, ...] = ()

    @property
    def net_file(self) -> Path:
        return self.path / self.net

    @property
    def route_files(self) -> list[Path]:
        return [self.path / r for r in self.routes]

    @property
    def additional_files(self) -> list[Path]:
        return [self.path / a for a in self.additional]

    def to_public(self) -> dict[str, Any]:
        """JSON-ready listing entry (no file-system paths: they are this machine's business)."""
        return {
            "name": self.name,
            "description": self.description,
            "step_length": self.step_length,
            "seed": self.seed,
            "warmup": self.warmup,
            "end_time": self.end_time,
            "lanes": self.lanes,
            "length_m": self.length_m,
            "tags": list(self.tags),
            "ego": self.ego.to_public(),
            "leader": self.leader.to_public() if self.leader else None,
            "background": dict(self.background),
        }

    @classmethod
    def from_toml(cls, data: dict[str, Any], path: Path) -> ScenarioInfo:
        try:
            ego_raw = dict(data["ego"])
            ego = EgoSpec(
                route_id=str(ego_raw["route_id"]),
                route=tuple(ego_raw["route"]),
                type=str(ego_raw.get("type", "ego_type")),
                depart_lane=int(ego_raw.get("depart_lane", 0)),
                depart_pos=float(ego_raw.get("depart_pos", 0.0)),
                depart_speed=float(ego_raw.get("depart_speed", 0.0)),
                gap=float(ego_raw["gap"]) if "gap" in ego_raw else None,
                route_repeat=int(ego_raw.get("route_repeat", 0)),
            )
            leader = None
            if "leader" in data:
                lr = dict(data["leader"])
                leader = LeaderSpec(
                    id=str(lr.get("id", "leader")),
                    route_id=str(lr.get("route_id", "leader_route")),
                    type=str(lr.get("type", "leader_type")),
                    length=float(lr.get("length", 4.5)),
                    default_profile=str(lr.get("default_profile", "stop_and_go")),
                )
            return cls(
                name=str(data["name"]),
                description=str(data.get("description", "")),
                path=path,
                net=str(data["net"]),
                routes=tuple(data.get("routes", ())),
                additional=tuple(data.get("additional", ())),
                ego=ego,
                step_length=float(data.get("step_length", 0.1)),
                seed=int(data.get("seed", 42)),
                warmup=float(data.get("warmup", 0.0)),
                end_time=float(data.get("end_time", 3600.0)),
                lanes=int(data.get("lanes", 1)),
                length_m=float(data["length_m"]) if "length_m" in data else None,
                tags=tuple(data.get("tags", ())),
                background=dict(data.get("background", {})),
                leader=leader,
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"bad scenario.toml in {path.name}: {exc!r}") from exc


@dataclass(frozen=True)
class EdgeInfo:
    """One edge of a scenario's network, as SUMO's ``net.xml`` gives it."""

    id: str
    lanes: int
    length: float
    """Length of its shortest lane [m]."""
    speed: tuple[float, ...]
    """Speed limit per lane index [m/s]."""


@lru_cache(maxsize=64)
def _edge(net_file: Path, edge_id: str) -> EdgeInfo:
    # The shipped nets are a few kB: one parse per (net, edge), kept for the process.
    for _, element in ET.iterparse(net_file, events=("end",)):
        if element.tag == "edge" and element.get("id") == edge_id:
            lanes = sorted(element.iter("lane"), key=lambda lane: int(lane.get("index", "0")))
            return EdgeInfo(
                id=edge_id,
                lanes=len(lanes),
                length=min(float(lane.get("length", "0")) for lane in lanes),
                speed=tuple(float(lane.get("speed", "0")) for lane in lanes),
            )
    raise ValueError(f"edge {edge_id!r} is not in {net_file.name}")


# A drawing needs the lanes' centre lines, not every vertex of a large imported net: past these
# bounds the geometry is cut (and says so) rather than sent as megabytes of JSON.
MAX_GEOMETRY_LANES = 2000
MAX_GEOMETRY_POINTS = 50_000
DEFAULT_LANE_WIDTH = 3.2  # SUMO's default when a lane has no width attribute


@dataclass(frozen=True)
class NetGeometry:
    """The lanes of a scenario's network as polylines in SUMO's x, y (metres), for drawing."""

    boundary: tuple[float, float, float, float]
    """xmin, ymin, xmax, ymax of the network (``convBoundary``)."""
    lanes: tuple[dict[str, Any], ...]
    truncated: bool = False

    def to_public(self) -> dict[str, Any]:
        return {
            "boundary": list(self.boundary),
            "lanes": list(self.lanes),
            "truncated": self.truncated,
        }


def _points(shape: str) -> list[list[float]]:
    points = []
    for pair in shape.split():
        x, _, y = pair.partition(",")
        points.append([round(float(x), 2), round(float(y), 2)])
    return points


@lru_cache(maxsize=16)
def _net_geometry(net_file: Path) -> NetGeometry:
    root = ET.parse(net_file).getroot()
    lanes: list[dict[str, Any]] = []
    total = 0
    truncated = False
    for edge in root.iter("edge"):
        for lane in edge.iter("lane"):
            shape = _points(lane.get("shape", ""))
            if len(shape) < 2:
                continue
            if len(lanes) >= MAX_GEOMETRY_LANES or total + len(shape) > MAX_GEOMETRY_POINTS:
                truncated = True
                break
            total += len(shape)
            lanes.append(
                {
                    "id": lane.get("id", ""),
                    "edge": edge.get("id", ""),
                    "index": int(lane.get("index", "0")),
                    # Junction-internal lanes join the edges; a drawing shows them as road too.
                    "internal": edge.get("function") == "internal",
                    "width": float(lane.get("width", DEFAULT_LANE_WIDTH)),
                    "shape": shape,
                }
            )
    location = root.find("location")
    raw = location.get("convBoundary", "") if location is not None else ""
    try:
        xmin, ymin, xmax, ymax = (float(v) for v in raw.split(","))
    except ValueError:
        xs = [p[0] for lane in lanes for p in lane["shape"]] or [0.0]
        ys = [p[1] for lane in lanes for p in lane["shape"]] or [0.0]
        xmin, ymin, xmax, ymax = min(xs), min(ys), max(xs), max(ys)
    return NetGeometry((xmin, ymin, xmax, ymax), tuple(lanes), truncated)


def net_geometry(info: ScenarioInfo) -> NetGeometry:
    """Lane shapes of the scenario's net, parsed once per process with ElementTree (no SUMO)."""
    return _net_geometry(info.net_file)


def start_edge(info: ScenarioInfo) -> EdgeInfo:
    """The first edge of the ego's route: where every client-chosen start value must fit."""
    return _edge(info.net_file, info.ego.route[0])


def check_start(
    info: ScenarioInfo,
    ego: dict[str, Any],
    leader_profile: Sequence[float] | None,
    *,
    max_speed: float,
) -> None:
    """Refuse start values SUMO would refuse (or fail on later), naming the field, before any
    SUMO starts: lane beyond the start edge's lanes, position beyond its length, a speed above
    the ego's top speed, a leader profile for a scenario without a replayed leader.

    Raises :class:`~service.errors.InvalidInput`. Values that only SUMO can judge (a vehicle
    in the way of the chosen position) are mapped to ``InvalidInput`` by the worker.
    """
    edge = start_edge(info)
    lane = ego.get("depart_lane")
    if lane is not None and not 0 <= int(lane) < edge.lanes:
        raise InvalidInput(
            f"ego.depart_lane: {lane} is not a lane of {info.name!r}'s start edge "
            f"{edge.id!r}, which has {edge.lanes} (0 to {edge.lanes - 1})"
        )
    speed = ego.get("depart_speed")
    if speed is not None and not 0 <= float(speed) <= max_speed:
        raise InvalidInput(
            f"ego.depart_speed: {speed} m/s is above the ego's top speed {max_speed:g} m/s"
        )
    pos = ego.get("depart_pos")
    if pos is not None and not 0 <= float(pos) <= edge.length:
        raise InvalidInput(
            f"ego.depart_pos: {pos} m is off {info.name!r}'s start edge {edge.id!r} "
            f"(0 to {edge.length:g} m)"
        )
    if info.leader is not None:
        gap = ego.get("gap", info.ego.gap)
        front = float(info.ego.depart_pos if pos is None else pos)
        front += float(gap if gap is not None else 25.0) + info.leader.length
        if front > edge.length:
            raise InvalidInput(
                f"ego.depart_pos: {pos} m leaves no room for the replayed leader ahead "
                f"(it would start at {front:g} m of {edge.length:g} m)"
            )
    if leader_profile is not None and info.leader is None:
        raise InvalidInput(
            f"leader_profile: scenario {info.name!r} has no replayed leader "
            "(only replay scenarios such as leader_replay take one)"
        )


def scenarios_root() -> Path:
    """Folder of the ``sumo_scenarios`` package (a real directory: it ships as package data)."""
    return Path(str(files(SCENARIO_PACKAGE)))


@lru_cache(maxsize=1)
def _load_all() -> dict[str, ScenarioInfo]:
    out: dict[str, ScenarioInfo] = {}
    root = files(SCENARIO_PACKAGE)
    for entry in sorted(root.iterdir(), key=lambda e: e.name):
        toml = entry / "scenario.toml"
        if not (entry.is_dir() and toml.is_file()):
            continue
        data = tomllib.loads(toml.read_text(encoding="utf-8"))
        info = ScenarioInfo.from_toml(data, Path(str(entry)))
        out[info.name] = info
    return out


def list_scenarios() -> list[ScenarioInfo]:
    """All scenarios shipped in ``sumo_scenarios``, sorted by name."""
    return list(_load_all().values())


def get_scenario(name: str) -> ScenarioInfo:
    """The scenario called ``name``; :class:`~service.errors.NotFound` if there is none."""
    try:
        return _load_all()[name]
    except KeyError:
        known = ", ".join(sorted(_load_all()))
        raise NotFound(f"unknown scenario {name!r}; known scenarios: {known}") from None


def find_sumo_binary(name: str = "sumo") -> str:
    """Absolute path of a SUMO executable (``sumo``, ``netconvert``, ...).

    Looks in the eclipse-sumo wheel, then ``$SUMO_HOME/bin``, then next to the Python executable,
    then ``PATH``. Raises :class:`~service.errors.SumoNotFound` with an install hint.
    """
    candidates: list[Path] = []
    spec = importlib.util.find_spec("sumo")  # the eclipse-sumo wheel; find_spec does not import
    if spec is not None and spec.submodule_search_locations:
        for loc in spec.submodule_search_locations:
            candidates.append(Path(loc) / "bin" / name)
    if os.environ.get("SUMO_HOME"):
        candidates.append(Path(os.environ["SUMO_HOME"]) / "bin" / name)
    candidates.append(Path(sys.executable).parent / name)
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return str(c)
    found = shutil.which(name)
    if found:
        return found
    raise SumoNotFound(f"SUMO executable {name!r} not found: {INSTALL_HINT}")


def check_sumo() -> dict[str, Any]:
    """Start-up check for the API process: SUMO binary present and libsumo importable.

    Uses ``find_spec`` so libsumo is located but *not* imported here. Raises
    :class:`~service.errors.SumoNotFound`.
    """
    sumo = find_sumo_binary("sumo")
    if importlib.util.find_spec("libsumo") is None:
        raise SumoNotFound(f"the libsumo Python module is not installed: {INSTALL_HINT}")
    return {"sumo": sumo, "libsumo": True, "scenarios": [s.name for s in list_scenarios()]}
