"""One live SUMO scenario with a controllable ego. Runs INSIDE a worker process.

libsumo keeps one simulation per process and is not thread-safe, so this module is only imported
by the worker (:mod:`service.sim.worker`) or by code that owns its process (benchmarks, tests).
libsumo itself is imported lazily (:func:`service.sim.sumo.load_libsumo`) so that merely
importing this module never loads SUMO.

What a session owns is the ego's session life: start, commands, recording, observations. How a
controller drives (controller loading, the delay line, the safety envelope, the set-speed rule,
the leader look-ahead) is :mod:`service.sim.control`, shared with the traffic runs; the ego's
vehicle type, insertion and surroundings are :mod:`service.sim.ego`.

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

When no command is given (or a controller returns NaN, or its step would leave the safety
envelope of :func:`service.sim.control.would_collide`) SUMO's own car-following model drives the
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
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Sequence
from typing import Any

from service.errors import InvalidInput, SimulationError
from service.sim import ego as ego_car
from service.sim import sumo, vtype
from service.sim.control import (
    Pilot,
    leader_ahead,
    load_controller,
    next_speed,
    set_speed_mode,
    would_collide,
)
from service.sim.ego import EGO_ID, NEARBY_RADIUS
from service.sim.scenarios import ScenarioInfo, default_leader_profile, get_scenario
from service.sim.sumo import build_sumo_command
from service.sim.vehicle import VehicleLimits, clip_accel, pedals_to_accel

__all__ = [
    "Simulation",
    "build_sumo_command",
    "default_leader_profile",
    "RECORDING_COLUMNS",
    "EGO_ID",
]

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
LANE_CHANGE_DURATION = 3.0  # s a lane-change request stays active (keeps the ego on the target)
LC_MODE_MANUAL = 1  # requests execute at once (the driver steers); strategic only if none
LC_MODE_SUMO = 1621  # SUMO default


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
        sumo.claim()
        self._closed = True  # until started: close() must not touch a SUMO it does not own
        self.info: ScenarioInfo = get_scenario(scenario)
        self.controller = load_controller(controller) if controller is not None else None
        self.ts = sumo.load_libsumo()
        self.seed = int(self.info.seed if seed is None else seed)
        self.dt = float(self.info.step_length if step_length is None else step_length)
        if not (0.001 <= self.dt <= 1.0):
            raise SimulationError(f"step_length must be in [0.001, 1] s, got {self.dt}")
        # What acts each step: the controller, with its driver's reaction delay if it has one.
        self._pilot = Pilot(self.controller, self.dt) if self.controller is not None else None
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
        sumo.claim(self)
        self._rec: dict[str, list[Any]] = {c: [] for c in RECORDING_COLUMNS}
        self.interventions = 0
        self.k = 0  # control steps taken since the ego entered
        self._last_accel = 0.0
        self._last_request: float | None = None
        self._manual: bool | None = None  # current speed-mode state of the ego (None: unknown)
        self._done = False
        try:
            self._start()
            self._insert()
            self._obs = self._read()
        except Exception:
            self.close()
            raise

    # ------------------------------------------------------------------ start-up
    def _start(self) -> None:
        info = self.info
        add = os.path.join(self._tmpdir, "ego.add.xml")
        with open(add, "w", encoding="utf-8") as fh:
            fh.write(ego_car.ego_vtype_xml(self.limits, self.model, self.params))
        cmd = build_sumo_command(info, step_length=self.dt, seed=self.seed, additional=[add])
        sumo.start(self.ts, cmd, info)
        self._started = True

    def _insert(self) -> None:
        ts = self.ts
        ego_car.insert(
            ts, self.info, self._ego_opts, dt=self.dt, leader_speed=self._leader_speed(0)
        )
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
        set_speed_mode(self.ts.vehicle, EGO_ID, manual)
        self.ts.vehicle.setLaneChangeMode(EGO_ID, LC_MODE_MANUAL if manual else LC_MODE_SUMO)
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
        leader = leader_ahead(veh, EGO_ID, self._min_gap)
        if leader is not None:
            leader_id, gap = leader
            leader_speed = veh.getSpeed(leader_id)
        else:
            leader_id, gap, leader_speed = None, None, None
        collision = EGO_ID in ts.simulation.getCollidingVehiclesIDList()
        nearby = ego_car.nearby_vehicles(
            veh.getContextSubscriptionResults(EGO_ID), ts.constants, x, y
        )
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
            veh.setSpeed(EGO_ID, next_speed(v, applied, dt))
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
        row = {col: obs.get(col) for col in RECORDING_COLUMNS}
        row.update(speed=v, accel=applied, requested_accel=request, throttle=throttle, brake=brake)
        for col, value in row.items():
            self._rec[col].append(value)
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
        if self._pilot is not None:
            # A human has the wheel: the controller's delayed perception restarts on give-back.
            self._pilot.reset()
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

    def _envelope_breached(self, accel: float) -> bool:
        obs = self._obs
        return would_collide(
            obs.get("gap"), float(obs["speed"]), obs.get("leader_speed"), accel, self.dt
        )

    def _controller_steps(
        self, steps: int, lane_change: int | None, target_lane: int | None
    ) -> dict[str, Any]:
        for i in range(steps):
            if self._done:
                break
            assert self._pilot is not None
            a: float | None = self._pilot(self._obs)
            if a is None or not math.isfinite(a) or self._envelope_breached(a):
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
        checked = ego_car.set_live_params(self.ts.vehicletype, params)
        if "minGap" in checked:
            self._min_gap = float(checked["minGap"])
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
