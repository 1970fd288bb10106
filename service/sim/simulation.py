"""One live SUMO scenario with a controllable ego. Runs INSIDE a worker process.

libsumo keeps one simulation per process and is not thread-safe, so this module is only imported
by the worker (:mod:`service.sim.worker`) or by code that owns its process (benchmarks, tests).
libsumo itself is imported lazily in :func:`_libsumo` so that merely importing this module (e.g.
for :func:`default_leader_profile`) never loads SUMO.

Ego control mechanism
---------------------
Each step the requested acceleration is clipped by :func:`service.sim.vehicle.clip_accel` and
applied by *setting the next speed*: ``vehicle.setSpeedMode(ego, 0)`` once (all of SUMO's safety,
acceleration and deceleration checks off, so SUMO does not second-guess the command) and then
``vehicle.setSpeed(ego, v + a*dt)`` before every ``simulationStep``. The speed after the step is
then exactly ``v + a*dt`` (tested to 1e-9). ``vehicle.setAcceleration`` was not used: it spreads
the change over a duration and has had precision problems (the resulting speed drifts from
``v + a*dt``), and the design requires the applied acceleration to be exactly what the response
reports. Positions use SUMO's ballistic update (``--step-method.ballistic``), so
``x[k+1] = x[k] + (v[k] + v[k+1])/2 * dt``, the exact kinematics of constant acceleration.

When no command is given (or a controller returns NaN) SUMO's own car-following model drives the
ego for that step: the speed mode goes back to 31 (SUMO default) and ``setSpeed(ego, -1)``
releases the speed. That is also how the *autopilot* (synthetic personas) works.

Recording convention
--------------------
Row k of :meth:`Simulation.recording` holds the state *before* step k (t, speed, gap, ...) and
the control applied during step k (accel, requested_accel, throttle, brake), so consecutive rows
satisfy ``speed[k+1] = speed[k] + accel[k]*dt`` -- the (x_k, u_k) pairs the IRL code expects.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from typing import Any

from service.errors import InvalidInput, SimulationError, SumoNotFound
from service.sim import vtype
from service.sim.scenarios import ScenarioInfo, get_scenario
from service.sim.vehicle import VehicleLimits, clip_accel, pedals_to_accel

__all__ = [
    "Simulation",
    "build_sumo_command",
    "default_leader_profile",
    "RECORDING_COLUMNS",
    "EGO_ID",
]

EGO_ID = "ego"
EGO_TYPE = "persona_ego"
RECORDING_COLUMNS = (
    "t",
    "speed",
    "gap",
    "leader_speed",
    "accel",
    "requested_accel",
    "throttle",
    "brake",
    "lane_index",
    "x",
    "y",
    "pos",
    "collision",
)
# Top speed of a replayed leader [m/s]: the leader_type's maxSpeed in the replay scenarios.
MAX_LEADER_SPEED = 70.0
NEARBY_RADIUS = 100.0
NEARBY_CAP = 16
LEADER_LOOKAHEAD = 250.0
LANE_CHANGE_DURATION = 3.0  # s a lane-change request stays active (keeps the ego on the target)
SPEED_MODE_MANUAL = 0  # every SUMO check off: the command is the speed
SPEED_MODE_SUMO = 31  # SUMO's default: safe speed, accel/decel limits, right of way
LC_MODE_MANUAL = 1  # requests execute at once (the driver steers); strategic only if none
LC_MODE_SUMO = 1621  # SUMO default


_ACTIVE: Simulation | None = None  # the one live Simulation of this process


# Safety envelope of controller-driven steps (see Simulation._would_collide).
TTC_THRESHOLD_S = 1.0
MIN_SAFE_GAP_M = 0.5


def _libsumo() -> Any:
    try:
        # libsumo prints a pyarrow-version warning on stdout at import; keep stdout clean for
        # JSON-printing callers. (The worker never imports pyarrow, so the mismatch is moot.)
        with contextlib.redirect_stdout(io.StringIO()):
            import libsumo  # noqa: PLC0415 - deliberately lazy, see module docstring
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise SumoNotFound(
            f"libsumo is not importable ({exc}); install it with `pip install libsumo eclipse-sumo`"
        ) from exc
    return libsumo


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


def build_sumo_command(
    info: ScenarioInfo,
    *,
    step_length: float,
    seed: int,
    additional: Sequence[str] = (),
    binary: str = "sumo",
) -> list[str]:
    """The SUMO command line for a scenario (shared by sessions and the benchmarks)."""
    cmd = [
        binary,
        "-n", str(info.net_file),
        "-r", ",".join(str(p) for p in info.route_files),
        "--step-length", repr(float(step_length)),
        "--seed", str(int(seed)),
        "--step-method.ballistic", "true",
        # Report collisions but keep simulating: the observation carries collision=true.
        "--collision.action", "warn",
        "--collision.check-junctions", "true",
        # Only physical overlap counts (SUMO's default would flag entering the minGap).
        "--collision.mingap-factor", "0",
        "--no-step-log", "true",
        "--no-warnings", "true",
        "--duration-log.disable", "true",
    ]  # fmt: skip
    adds = [*(str(p) for p in info.additional_files), *(str(a) for a in additional)]
    if adds:
        cmd += ["-a", ",".join(adds)]
    if info.leader is not None:
        # Replay harness: the initial gap/speed must be exactly what was asked, even when
        # SUMO would consider it unsafe (it is the recorded situation).
        cmd += ["--insertion-checks", "none"]
    return cmd


def _load_controller(data: bytes) -> Any:
    # service.irl is pure numpy; imported here so a plain session does not load it.
    from service.irl.artifact import Controller  # noqa: PLC0415

    try:
        return Controller.from_bytes(bytes(data))
    except ValueError as exc:
        raise SimulationError(f"cannot load the controller: {exc}") from exc


class Simulation:
    """A scenario loaded in libsumo with the ego inserted and in the network.

    Parameters
    ----------
    scenario: name of a folder in ``sumo_scenarios``.
    seed: SUMO's random seed (default: the scenario's).
    step_length: dt [s] (default: the scenario's, 0.1).
    ego: overrides of the scenario's ``[ego]``: ``depart_pos``, ``depart_speed``,
        ``depart_lane``, ``gap`` (to the leader, replay scenarios), ``route`` (edge list),
        ``limits`` (``VehicleLimits`` fields), ``model`` / ``params`` (SUMO car-following model
        and vType attributes for the autopilot, e.g. ``{"model": "IDM", "params": {"tau": 1.2}}``;
        aliases T, a, b, s0, v0), ``autopilot`` (bool: SUMO drives the ego when no command).
    leader_profile: leader speeds [m/s], one per step from the ego's insertion (replay scenarios
        only); after the end the leader keeps the last speed. Default: the scenario's profile.
    controller: a serialized controller artifact (:mod:`service.irl.artifact`); when given, a
        step without acceleration/pedals is driven by it (``u = h(gap, v, v_leader, a_prev)``),
        and a NaN answer hands that step to SUMO (counted in ``obs["interventions"]``).
    """

    def __init__(
        self,
        scenario: str,
        *,
        seed: int | None = None,
        step_length: float | None = None,
        ego: dict[str, Any] | None = None,
        leader_profile: Sequence[float] | None = None,
        controller: bytes | None = None,
    ) -> None:
        global _ACTIVE
        if _ACTIVE is not None and not _ACTIVE.closed:
            # libsumo has one simulation per process; a second start would silently hijack it.
            raise SimulationError(
                "a Simulation is already running in this process (libsumo allows one); close it "
                "or use service.sim.worker.SessionProcess"
            )
        self._closed = True  # until started: close() must not touch a SUMO it does not own
        self.info: ScenarioInfo = get_scenario(scenario)
        self.controller = _load_controller(controller) if controller is not None else None
        self.ts = _libsumo()
        self.seed = int(self.info.seed if seed is None else seed)
        self.dt = float(self.info.step_length if step_length is None else step_length)
        if not (0.001 <= self.dt <= 1.0):
            raise SimulationError(f"step_length must be in [0.001, 1] s, got {self.dt}")
        # What acts each step: the controller, with its driver's reaction delay if it has one.
        self._driver = self.controller.driven(self.dt) if self.controller is not None else None
        # None means "not given" (wire models send every optional field).
        ego = {k: v for k, v in (ego or {}).items() if v is not None}
        self.limits = VehicleLimits(**dict(ego.pop("limits", {}) or {}))
        # Both reach SUMO's vType file: only known attributes with bounded values (vtype.py).
        try:
            model = ego.pop("model", None)
            self.model = vtype.check_model(model) if model is not None else None
            self.params = vtype.check_params(ego.pop("params", None))
        except ValueError as exc:
            raise InvalidInput(str(exc)) from exc
        self.autopilot_enabled = bool(ego.pop("autopilot", False))
        self._ego_opts = ego
        leader = self.info.leader
        if leader_profile is not None and leader is None:
            raise InvalidInput(f"leader_profile: scenario {scenario!r} has no replayed leader")
        self.leader_id = leader.id if leader else None
        self._profile = [max(0.0, float(v)) for v in leader_profile] if leader_profile else None
        if self._profile is not None and not all(
            math.isfinite(v) and v <= MAX_LEADER_SPEED for v in self._profile
        ):
            raise InvalidInput(
                f"leader_profile: speeds must be finite, 0 to {MAX_LEADER_SPEED:g} m/s"
            )
        self._profile_kind = leader.default_profile if leader else "stop_and_go"
        self._tmpdir = tempfile.mkdtemp(prefix="persona-sim-")
        self._closed = False
        _ACTIVE = self
        self._rec: dict[str, list[Any]] = {c: [] for c in RECORDING_COLUMNS}
        self.interventions = 0
        self.k = 0  # control steps taken since the ego entered
        self._last_accel = 0.0
        self._last_request: float | None = None
        self._last_pedals: tuple[float | None, float | None] = (None, None)
        self._manual: bool | None = None  # current speed-mode state of the ego (None: unknown)
        self._done = False
        self._collided_ever = False
        try:
            self._start()
            self._insert()
            self._obs = self._read()
        except Exception:
            self.close()
            raise

    # ------------------------------------------------------------------ start-up
    def _ego_vtype_xml(self) -> str:
        lim = self.limits
        attrs: dict[str, Any] = {
            "id": EGO_TYPE,
            "vClass": "passenger",
            "length": lim.length,
            "width": lim.width,
            "minGap": lim.min_gap,
            "accel": lim.max_accel,
            "decel": lim.comfortable_decel,
            "emergencyDecel": lim.max_decel,
            "maxSpeed": lim.max_speed,
            "speedFactor": 1.0,  # the desired speed is exactly min(maxSpeed, speed limit)
            "color": "1,0,0",
        }
        if self.model:
            attrs["carFollowModel"] = self.model
            if self.model in ("Krauss", "KraussOrig1", "KraussPS", "EIDM", "IDM"):
                attrs["sigma"] = 0.0  # deterministic personas unless sigma is asked for
        attrs.update(self.params)  # validated in __init__: known attributes, bounded numbers
        if float(attrs["decel"]) > float(attrs["emergencyDecel"]):
            attrs["emergencyDecel"] = attrs["decel"]
        return vtype.vtype_xml(attrs)

    def _start(self) -> None:
        info = self.info
        add = os.path.join(self._tmpdir, "ego.add.xml")
        with open(add, "w", encoding="utf-8") as fh:
            fh.write(self._ego_vtype_xml())
        cmd = build_sumo_command(info, step_length=self.dt, seed=self.seed, additional=[add])
        try:
            self.ts.start(cmd)
        except Exception as exc:
            raise SimulationError(f"SUMO failed to load scenario {info.name!r}: {exc}") from exc
        self._started = True

    def _insert(self) -> None:
        ts, info, opts = self.ts, self.info, self._ego_opts
        if info.warmup > 0:
            ts.simulationStep(info.warmup)
        spec = info.ego
        route_id = spec.route_id
        if opts.get("route"):
            route_id = "persona_ego_route"
            ts.route.add(route_id, [str(e) for e in opts["route"]])
        depart_pos = float(opts.get("depart_pos", spec.depart_pos))
        depart_speed = float(opts.get("depart_speed", spec.depart_speed))
        depart_lane = int(opts.get("depart_lane", spec.depart_lane))
        gap = opts.get("gap", spec.gap)
        if self.leader_id is not None:
            leader = info.leader
            assert leader is not None
            lpos = depart_pos + float(gap if gap is not None else 25.0) + leader.length
            ts.vehicle.add(
                self.leader_id,
                leader.route_id,
                typeID=leader.type,
                departLane="0",
                departPos=repr(lpos),
                departSpeed=repr(self._leader_speed(0)),
            )
        elif gap is not None and "gap" in opts:
            raise SimulationError(f"scenario {info.name!r} has no leader to keep a gap to")
        # Start values the client chose are named in the error: SUMO's refusal of one of them
        # is bad input (422), while a refusal of the scenario's own defaults is our fault.
        chosen = [f"ego.{k}" for k in ("depart_pos", "depart_speed", "depart_lane") if k in opts]
        where = f"depart_speed {depart_speed} m/s, depart_pos {depart_pos} m, lane {depart_lane}"
        refused = InvalidInput if chosen else SimulationError
        fields = " or ".join(chosen) if chosen else "the scenario's start"
        try:
            ts.vehicle.add(
                EGO_ID,
                route_id,
                typeID=EGO_TYPE,
                departLane=str(depart_lane),
                departPos=repr(depart_pos),
                departSpeed=repr(depart_speed),
            )
            # Busy scenarios may block the insertion spot for a few steps; wait (bounded).
            for _ in range(int(60.0 / self.dt)):
                ts.simulationStep()
                if EGO_ID in ts.vehicle.getIDList():
                    break
                if EGO_ID not in ts.simulation.getPendingVehicles():
                    # SUMO dropped it (e.g. depart speed above the speed limit): say so at once.
                    raise refused(
                        f"{fields}: SUMO refused to insert the ego into {info.name!r} ({where}); "
                        "the speed may exceed the lane's limit or the position may be off the road"
                    )
            else:
                raise refused(
                    f"{fields}: the ego could not be inserted into {info.name!r} within 60 s "
                    f"({where}); another vehicle is in the way or the speed is too high there"
                )
        except ts.TraCIException as exc:
            raise refused(f"{fields}: SUMO refused the ego's start ({where}): {exc}") from exc
        if self.leader_id is not None:
            if self.leader_id not in ts.vehicle.getIDList():
                raise SimulationError("the replay leader was not inserted")
            ts.vehicle.setSpeedMode(self.leader_id, SPEED_MODE_MANUAL)
            ts.vehicle.setLaneChangeMode(self.leader_id, 0)
        self._min_gap = ts.vehicle.getMinGap(EGO_ID)
        self._lanes_cache: dict[str, int] = {}
        self.t0 = ts.simulation.getTime()
        ts.vehicle.subscribeContext(
            EGO_ID,
            ts.constants.CMD_GET_VEHICLE_VARIABLE,
            NEARBY_RADIUS,
            [ts.constants.VAR_POSITION, ts.constants.VAR_SPEED, ts.constants.VAR_LANE_INDEX],
        )
        self._set_manual(not self.autopilot_enabled)

    def _leader_speed(self, k: int) -> float:
        if self._profile is not None:
            return self._profile[min(k, len(self._profile) - 1)]
        return max(0.0, default_leader_profile(k * self.dt, self._profile_kind))

    def _set_manual(self, manual: bool) -> None:
        if self._manual is manual:
            return
        v = self.ts.vehicle
        if manual:
            v.setSpeedMode(EGO_ID, SPEED_MODE_MANUAL)
            v.setLaneChangeMode(EGO_ID, LC_MODE_MANUAL)
        else:
            v.setSpeedMode(EGO_ID, SPEED_MODE_SUMO)
            v.setLaneChangeMode(EGO_ID, LC_MODE_SUMO)
            v.setSpeed(EGO_ID, -1.0)  # hand the speed back to the car-following model
        self._manual = manual

    # ------------------------------------------------------------------ reading
    def _read(self) -> dict[str, Any]:
        ts = self.ts
        veh = ts.vehicle
        t = ts.simulation.getTime()
        try:
            speed = veh.getSpeed(EGO_ID)
        except ts.TraCIException:
            return self._gone(t)
        lane_id = veh.getLaneID(EGO_ID)
        x, y = veh.getPosition(EGO_ID)
        leader = veh.getLeader(EGO_ID, LEADER_LOOKAHEAD)
        if leader and leader[0]:
            leader_id = leader[0]
            gap = leader[1] + self._min_gap  # SUMO measures from front bumper + minGap
            leader_speed = veh.getSpeed(leader_id)
        else:
            leader_id, gap, leader_speed = None, None, None
        collision = EGO_ID in ts.simulation.getCollidingVehiclesIDList()
        self._collided_ever |= collision
        nearby = []
        ctx = veh.getContextSubscriptionResults(EGO_ID)
        if ctx:
            c = ts.constants
            for vid, r in ctx.items():
                if vid == EGO_ID:
                    continue
                px, py = r[c.VAR_POSITION]
                d = math.hypot(px - x, py - y)
                nearby.append(
                    {
                        "id": vid,
                        "x": px,
                        "y": py,
                        "speed": r[c.VAR_SPEED],
                        "lane_index": r[c.VAR_LANE_INDEX],
                        "distance": d,
                    }
                )
            if len(nearby) > 1:
                nearby.sort(key=lambda n: n["distance"])
                del nearby[NEARBY_CAP:]
        done = collision or (t - self.t0) >= self.info.end_time - 1e-9
        return {
            "t": t,
            "step": self.k,
            "speed": speed,
            "accel": self._last_accel,
            "requested_accel": self._last_request,
            "gap": gap,
            "leader_id": leader_id,
            "leader_speed": leader_speed,
            "lane_index": veh.getLaneIndex(EGO_ID),
            "lane_id": lane_id,
            "edge_id": veh.getRoadID(EGO_ID),
            "pos": veh.getLanePosition(EGO_ID),
            "x": x,
            "y": y,
            "angle": veh.getAngle(EGO_ID),
            "collision": collision,
            "done": done,
            "nearby": nearby,
        }

    def _gone(self, t: float) -> dict[str, Any]:
        """Observation once the ego has left the network (arrived or removed)."""
        last = dict(getattr(self, "_obs", {}) or {})
        last.update(t=t, step=self.k, done=True, nearby=[], collision=False)
        if not last.get("lane_id"):
            raise SimulationError("the ego is not in the network")
        return last

    # ------------------------------------------------------------------ stepping
    def observe(self) -> dict[str, Any]:
        """The current observation (no simulation step)."""
        return self._obs

    def _one_step(
        self,
        acceleration: float | None,
        throttle: float | None,
        brake: float | None,
        lane_change: int | None,
        target_lane: int | None,
    ) -> None:
        obs = self._obs
        v = obs["speed"]
        dt = self.dt
        veh = self.ts.vehicle
        if self.leader_id is not None:
            try:
                veh.setSpeed(self.leader_id, self._leader_speed(self.k + 1))
            except self.ts.TraCIException:
                # The replayed leader reached the end of the road and left the network: the
                # episode ends here (before, the next call failed on an unknown vehicle).
                self._done = True
                self._obs = {**obs, "done": True}
                return
        request: float | None = None
        if throttle is not None or brake is not None:
            request = pedals_to_accel(throttle or 0.0, brake or 0.0, v, self.limits)
        elif acceleration is not None:
            request = float(acceleration)
            if not math.isfinite(request):
                request = None
        if request is not None:
            self._set_manual(True)
            applied = clip_accel(request, v, dt, self.limits)
            # max(0, .): a negative value (-1e-17 from rounding at a stop) would tell SUMO to
            # hand the speed back to its car-following model.
            veh.setSpeed(EGO_ID, max(0.0, v + applied * dt))
        else:
            self._set_manual(False)
            applied = math.nan  # measured after the step
        if lane_change or target_lane is not None:
            n_lanes = self._n_lanes(obs["lane_id"], obs["edge_id"])
            target = target_lane if target_lane is not None else obs["lane_index"] + lane_change
            target = max(0, min(n_lanes - 1, int(target)))
            if target != obs["lane_index"]:
                veh.changeLane(EGO_ID, target, LANE_CHANGE_DURATION)
        self.ts.simulationStep()
        self.k += 1
        new = self._read()
        if math.isnan(applied):
            applied = (new["speed"] - v) / dt
            new["accel"] = applied
        self._last_accel = new["accel"] = applied
        self._last_request = new["requested_accel"] = request
        rec = self._rec
        rec["t"].append(obs["t"])
        rec["speed"].append(v)
        rec["gap"].append(obs["gap"])
        rec["leader_speed"].append(obs["leader_speed"])
        rec["accel"].append(applied)
        rec["requested_accel"].append(request)
        rec["throttle"].append(throttle)
        rec["brake"].append(brake)
        rec["lane_index"].append(obs["lane_index"])
        rec["x"].append(obs["x"])
        rec["y"].append(obs["y"])
        rec["pos"].append(obs["pos"])
        rec["collision"].append(obs["collision"])
        self._obs = new
        if new["done"]:
            self._done = True

    def _n_lanes(self, lane_id: str, edge_id: str) -> int:
        n = self._lanes_cache.get(edge_id)
        if n is None:
            n = self.ts.edge.getLaneNumber(edge_id) if not edge_id.startswith(":") else 1
            self._lanes_cache[edge_id] = n
        return n

    def step(
        self,
        acceleration: float | None = None,
        throttle: float | None = None,
        brake: float | None = None,
        lane_change: int | None = None,
        target_lane: int | None = None,
        steps: int = 1,
    ) -> dict[str, Any]:
        """Advance ``steps`` steps with the same command and return the last observation.

        Give ``acceleration`` [m/s²] or ``throttle``/``brake`` in [0, 1] (pedals win if both);
        with neither, SUMO's car-following model drives the ego for these steps. ``lane_change``
        is -1 (right), 0 or +1 (left); ``target_lane`` an absolute lane index. A lane change is
        requested on the first of the ``steps`` only. After ``done`` the last observation is
        returned unchanged.
        """
        self._check_open()
        if lane_change not in (None, -1, 0, 1):
            raise SimulationError(f"lane_change must be -1, 0 or +1, got {lane_change!r}")
        if (
            self.controller is not None
            and acceleration is None
            and throttle is None
            and (brake is None)
        ):
            return self._controller_steps(max(1, int(steps)), lane_change, target_lane)
        if self._driver is not None and hasattr(self._driver, "reset"):
            # A human has the wheel: the controller's delayed perception restarts on give-back.
            self._driver.reset()
        for i in range(max(1, int(steps))):
            if self._done:
                break
            self._one_step(
                acceleration,
                throttle,
                brake,
                lane_change if i == 0 else None,
                target_lane if i == 0 else None,
            )
        return self._obs

    def _controller_act(self, obs: dict[str, Any]) -> float:
        assert self._driver is not None
        return float(self._driver.act(obs["gap"], obs["speed"], obs["leader_speed"], obs["accel"]))

    def _would_collide(self, obs: dict[str, Any], accel: float) -> bool:
        """The safety envelope: after this step, would the time to collision with the
        leader fall below ``TTC_THRESHOLD_S`` (or the gap below ``MIN_SAFE_GAP_M``)? Then
        SUMO's own car-following drives the step instead (an intervention)."""
        gap, leader_speed = obs.get("gap"), obs.get("leader_speed")
        if gap is None or leader_speed is None:
            return False
        speed = float(obs["speed"])
        next_speed = max(0.0, speed + accel * self.dt)
        next_gap = gap + (leader_speed - 0.5 * (speed + next_speed)) * self.dt
        if next_gap < MIN_SAFE_GAP_M:
            return True
        closing = next_speed - leader_speed
        return closing > 0 and next_gap / closing < TTC_THRESHOLD_S

    def _controller_steps(
        self, steps: int, lane_change: int | None, target_lane: int | None
    ) -> dict[str, Any]:
        for i in range(steps):
            if self._done:
                break
            a: float | None = self._controller_act(self._obs)
            if a is None or not math.isfinite(a) or self._would_collide(self._obs, a):
                self.interventions += 1
                a = None
            self._one_step(
                a,
                None,
                None,
                lane_change if i == 0 else None,
                target_lane if i == 0 else None,
            )
        self._obs["interventions"] = self.interventions
        return self._obs

    def step_controlled(
        self, act_fn: Callable[[dict[str, Any]], float | None] | None = None, steps: int = 1
    ) -> dict[str, Any]:
        """Step with ``act_fn(obs) -> accel``; a NaN/None answer lets SUMO drive that step.

        Each such fallback counts as an intervention (``obs["interventions"]``). Without
        ``act_fn`` the session's loaded controller acts.
        """
        self._check_open()
        if act_fn is None:
            if self.controller is None:
                raise SimulationError("no act_fn given and no controller loaded in this session")
            return self._controller_steps(max(1, int(steps)), None, None)
        for _ in range(max(1, int(steps))):
            if self._done:
                break
            a = act_fn(self._obs)
            if a is None or not math.isfinite(float(a)):
                self.interventions += 1
                self._one_step(None, None, None, None, None)
            else:
                self._one_step(float(a), None, None, None, None)
        self._obs["interventions"] = self.interventions
        return self._obs

    def autopilot(
        self, model: str | None = None, params: dict[str, Any] | None = None, enabled: bool = True
    ) -> dict[str, Any]:
        """Let SUMO's car-following model drive the ego when no command is given.

        The model itself is fixed when the simulation starts (``ego={"model": ...}``): SUMO
        cannot swap a vType's model at run time. ``params`` adjusts the parameters SUMO can
        change live (tau/T, accel/a, decel/b, minGap/s0, maxSpeed/v0, sigma).
        """
        self._check_open()
        current = self.model or "Krauss"
        if model is not None and model != current:
            raise SimulationError(
                f"the ego's car-following model is {current!r}; start the session with "
                f"ego={{'model': {model!r}}} to use another one"
            )
        vt = self.ts.vehicletype
        setters = {
            "tau": vt.setTau,
            "accel": vt.setAccel,
            "decel": vt.setDecel,
            "minGap": vt.setMinGap,
            "maxSpeed": vt.setMaxSpeed,
            "sigma": vt.setImperfection,
        }
        try:
            checked = vtype.check_params(params)
        except ValueError as exc:
            raise InvalidInput(str(exc)) from exc
        for name, value in checked.items():
            if name not in setters:
                raise InvalidInput(f"parameter {name!r} cannot be changed during a session")
            setters[name](EGO_TYPE, float(value))
            if name == "minGap":
                self._min_gap = float(value)
        self.autopilot_enabled = bool(enabled)
        return {"model": current, "enabled": self.autopilot_enabled}

    def run(self, steps: int) -> dict[str, Any]:
        """``steps`` steps with no command (SUMO drives the ego); returns the last observation."""
        return self.step(steps=steps)

    # ------------------------------------------------------------------ results
    def recording(self) -> dict[str, list[Any]]:
        """Columns of every completed step (see the module docstring for the convention)."""
        return {k: list(v) for k, v in self._rec.items()}

    def info_dict(self) -> dict[str, Any]:
        return {
            "scenario": self.info.name,
            "seed": self.seed,
            "step_length": self.dt,
            "limits": self.limits.to_dict(),
            "model": self.model,
            "leader_id": self.leader_id,
            "controller": self.controller is not None,
        }

    @property
    def closed(self) -> bool:
        return bool(self._closed)

    def _check_open(self) -> None:
        if self._closed:
            raise SimulationError("the simulation is closed")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if getattr(self, "_started", False):
            # Closing a broken SUMO must not raise: close() runs on error paths too.
            with contextlib.suppress(Exception):
                self.ts.close()
        shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
