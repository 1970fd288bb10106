"""Controllers in traffic: several SUMO vehicles driven by personal controllers. Runs INSIDE a job
process.

One libsumo simulation per process (see :mod:`service.sim.sumo`); libsumo is imported lazily in
:func:`run_traffic` so that importing this module (e.g. the API validating a request) never
loads SUMO.

How a controlled vehicle is driven
----------------------------------
Exactly like a session's ego, by the same code (:mod:`service.sim.control`): every step its
controller computes an acceleration from what its driver perceived (gap, speed, leader speed,
previous acceleration; through the controller's reaction-delay line, one per vehicle), and the
vehicle's next speed is set with ``setSpeedMode(v, 0)`` + ``setSpeed(v, max(0, v + a*dt))``
(capped at the vehicle's maxSpeed) under the ballistic update. The vehicle's action step is set
to the simulation step on take-over: background vTypes may have a longer one (ring_road: 0.5 s,
a human reaction delay) and SUMO only applies speed commands at action points, so without this
a command would be held for several steps.

The safety envelope is the session's (:func:`service.sim.control.would_collide`): a NaN answer,
a predicted time to collision below 1 s or a gap below 0.5 m after the step hands *that
vehicle, that step* back to SUMO's car-following model (speed mode 31, ``setSpeed(-1)``) and
counts as an intervention. Controllers are evaluated vectorised, one ``act_batch`` call per
controller per step.

Measurement
-----------
The scenario's warm-up (e.g. highway_straight fills its road for 60 s) is simulated first and
not measured; the FCD output starts after it too. Controlled vehicles are measured every step;
the whole fleet (mean speed, time headway, TTC, ring-road waves) is sampled every
:data:`FLEET_SAMPLE_S` seconds, which keeps long runs on busy roads cheap (TraCI reads per
vehicle dominate the cost) while the distributions stay representative. Throughput counts
vehicles entering one edge (the ring's start edge on ``ring`` scenarios -- i.e. laps -- else the
last edge of the scenario's ego route), every step. The measures themselves are
:mod:`service.sim.traffic_metrics`.

Collisions use ``--collision.action warn`` (from :func:`build_sumo_command`) so the run goes on;
a collision is counted once when a (collider, victim) pair starts overlapping. Teleporting is
off (``--time-to-teleport -1``) so a jam stays a jam instead of vehicles vanishing.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.errors import SimulationError
from service.sim import control, sumo
from service.sim.scenarios import ScenarioInfo, get_scenario
from service.sim.sumo import build_sumo_command
from service.sim.traffic_metrics import PERCENTILES, TrafficMetrics, VehicleMetrics

__all__ = ["run_traffic", "TrafficRun", "PERCENTILES", "FLEET_SAMPLE_S", "MAX_CONTROLLERS"]

FLEET_SAMPLE_S = 1.0  # period of the whole-fleet samples (controlled vehicles: every step)
MAX_CONTROLLERS = 10


@dataclass
class _Controlled:
    """A vehicle a controller drives: its driver, its SUMO state, its metrics."""

    pilot: control.Pilot
    max_speed: float
    metrics: VehicleMetrics
    manual: bool | None = None  # current speed mode (None: not yet set)
    prev_accel: float = 0.0  # the applied acceleration of the last step (NaN: SUMO drove it)

    @property
    def vid(self) -> str:
        return self.metrics.vid


class TrafficRun:
    """One traffic run in a started SUMO: :meth:`run` steps it and returns its metrics.

    ``count``: take over the first ``count`` vehicles that appear; ``share``: instead, each with
    this probability (seeded RNG). Vehicles get the controllers round robin.
    """

    def __init__(
        self,
        ts: Any,
        info: ScenarioInfo,
        policies: list[Any],
        *,
        count: int | None,
        share: float | None,
        duration_s: float,
        seed: int,
        dt: float,
        progress: Callable[[float], None] | None = None,
    ) -> None:
        self.ts, self.veh, self.info, self.policies = ts, ts.vehicle, info, policies
        self.count, self.share, self.dt, self.progress = count, share, dt, progress
        self.rng = np.random.default_rng(seed)
        route = list(info.ego.route)
        is_ring = "ring" in info.tags
        self.metrics = TrafficMetrics(
            scenario=info.name,
            warmup_s=float(info.warmup),
            step_length=dt,
            seed=seed,
            steps=max(1, int(round(duration_s / dt))),
            controllers=len(policies),
            count_edge=route[0] if is_ring else route[-1],
            is_ring=is_ring,
            sample_every=max(1, int(round(FLEET_SAMPLE_S / dt))),
        )
        self.controlled: dict[str, _Controlled] = {}
        self._min_gaps: dict[str, float] = {}
        self._pending: list[str] = []
        self._seen: set[str] = set()
        self._colliding: set[tuple[str, str]] = set()
        self._on_count_edge: set[str] = set()
        self._last_report = -1

    # ------------------------------------------------------------------ the loop
    def run(self) -> TrafficMetrics:
        ts, sim, m = self.ts, self.ts.simulation, self.metrics
        # Warm-up (unmeasured), then one step so that vehicles departing at t=0 are in the network.
        if m.warmup_s > 0:
            ts.simulationStep(m.warmup_s)
        ts.simulationStep()
        t_start = sim.getTime()
        self._pending = list(self.veh.getIDList())
        self._seen = set(self._pending)
        self._on_count_edge = set(ts.edge.getLastStepVehicleIDs(m.count_edge))
        for k in range(m.steps):
            self._take_over(round(sim.getTime() - t_start, 9))
            speeds_before = self._drive()
            if k % m.sample_every == 0:
                self._sample_fleet(k)  # before the step, the same instant as the drive's reads
            ts.simulationStep()
            self._after_step(speeds_before)
            self._report(k)
        m.duration_s = sim.getTime() - t_start
        m.vehicles_seen = len(self._seen)
        return m

    def _min_gap(self, vid: str) -> float:
        g = self._min_gaps.get(vid)
        if g is None:
            g = self._min_gaps[vid] = float(self.veh.getMinGap(vid))
        return g

    def _leader(self, vid: str) -> tuple[float, float]:
        """(bumper-to-bumper gap, leader speed); NaN, NaN without a leader in range."""
        lead = control.leader_ahead(self.veh, vid, self._min_gap(vid))
        if lead is None:
            return math.nan, math.nan
        return lead[1], float(self.veh.getSpeed(lead[0]))

    def _take_over(self, since: float) -> None:
        """Hand the vehicles that appeared since the last step to controllers (or not)."""
        for vid in self._pending:
            if self.count is not None:
                take = len(self.metrics.vehicles) < self.count
            else:
                assert self.share is not None
                take = bool(self.rng.random() < self.share)
            if not take:
                continue
            index = len(self.metrics.vehicles) % len(self.policies)
            vehicle = _Controlled(
                pilot=control.Pilot(self.policies[index], self.dt),
                max_speed=float(self.veh.getMaxSpeed(vid)),
                metrics=VehicleMetrics(vid=vid, controller=index, since=since),
            )
            self._min_gap(vid)
            self.veh.setActionStepLength(vid, self.dt)
            self.controlled[vid] = vehicle
            self.metrics.vehicles.append(vehicle.metrics)
        self._pending = []

    def _drive(self) -> dict[str, float]:
        """The controlled vehicles' step: read their state, one ``act_batch`` per controller on
        what each driver perceived, the envelope, the commands. Returns the speeds before it."""
        live = [c for c in self.controlled.values() if c.metrics.in_network]
        if not live:
            return {}
        state = np.empty((len(live), 4))  # gap, speed, leader speed, previous acceleration
        for i, c in enumerate(live):
            state[i, 1] = self.veh.getSpeed(c.vid)
            state[i, 0], state[i, 2] = self._leader(c.vid)
            state[i, 3] = c.prev_accel
        # Each controller acts on what its vehicle's driver perceived (reaction delay); the
        # envelope and the metrics below use the current state.
        perceived = state.copy()
        for i, c in enumerate(live):
            if c.pilot.delay_steps:
                perceived[i] = c.pilot.perceive(tuple(perceived[i]))
        accels = np.full(len(live), np.nan)
        by_controller: dict[int, list[int]] = {}
        for i, c in enumerate(live):
            by_controller.setdefault(c.metrics.controller, []).append(i)
        for index, rows in by_controller.items():
            ix = np.asarray(rows)
            with np.errstate(all="ignore"):
                accels[ix] = self.policies[index].act_batch(*perceived[ix].T)
        for i, c in enumerate(live):
            g, v, vl = float(state[i, 0]), float(state[i, 1]), float(state[i, 2])
            c.metrics.sample(g, v, vl, self.dt)
            self._command(c, g, v, vl, float(accels[i]))
        return {c.vid: float(state[i, 1]) for i, c in enumerate(live)}

    def _command(self, c: _Controlled, gap: float, speed: float, lspeed: float, a: float) -> None:
        """Set the vehicle's next speed, or hand this step to SUMO (an intervention)."""
        manual = math.isfinite(a) and not control.would_collide(gap, speed, lspeed, a, self.dt)
        if c.manual is not manual:
            control.set_speed_mode(self.veh, c.vid, manual)
            c.manual = manual
        if not manual:
            c.metrics.interventions += 1
            c.prev_accel = math.nan  # measured after the step
            return
        nxt = control.next_speed(speed, a, self.dt, c.max_speed)
        self.veh.setSpeed(c.vid, nxt)
        c.prev_accel = (nxt - speed) / self.dt

    def _sample_fleet(self, k: int) -> None:
        speeds: dict[str, float] = {}
        leaders: dict[str, tuple[float, float]] = {}
        for vid in self.veh.getIDList():
            speeds[vid] = float(self.veh.getSpeed(vid))
            leaders[vid] = self._leader(vid)
        self.metrics.sample_fleet(k, speeds, leaders)

    def _after_step(self, speeds_before: dict[str, float]) -> None:
        """Departures, arrivals, the accelerations SUMO applied, collisions, the edge count."""
        sim, m = self.ts.simulation, self.metrics
        for vid in sim.getDepartedIDList():
            if vid not in self._seen:
                self._seen.add(vid)
                self._pending.append(vid)
        for vid in sim.getArrivedIDList():
            gone = self.controlled.get(vid)
            if gone is not None:
                gone.metrics.in_network = False
        for vid, v0 in speeds_before.items():
            c = self.controlled[vid]
            if c.metrics.in_network and math.isnan(c.prev_accel):
                c.prev_accel = (float(self.veh.getSpeed(vid)) - v0) / self.dt
        pairs = {(col.collider, col.victim) for col in sim.getCollisions()}
        for pair in pairs - self._colliding:
            m.collisions_total += 1
            parties = [self.controlled[vid] for vid in pair if vid in self.controlled]
            for party in parties:
                party.metrics.collisions += 1
            m.collisions_controlled += int(bool(parties))
        self._colliding = pairs
        now_on = set(self.ts.edge.getLastStepVehicleIDs(m.count_edge))
        m.entries += len(now_on - self._on_count_edge)
        self._on_count_edge = now_on

    def _report(self, k: int) -> None:
        if self.progress is None:
            return
        pct = (100 * (k + 1)) // self.metrics.steps
        if pct != self._last_report:
            self._last_report = pct
            self.progress((k + 1) / self.metrics.steps)


def _check_request(
    controllers: list[bytes], count: int | None, share: float | None, duration_s: float
) -> None:
    if not controllers:
        raise SimulationError("at least one controller is needed")
    if len(controllers) > MAX_CONTROLLERS:
        raise SimulationError(f"at most {MAX_CONTROLLERS} controllers per run")
    if (count is None) == (share is None):
        raise SimulationError("give exactly one of count or share")
    if count is not None and count < 0:
        raise SimulationError("count must be >= 0")
    if share is not None and not 0.0 <= share <= 1.0:
        raise SimulationError("share must be in [0, 1]")
    if not duration_s > 0:
        raise SimulationError("duration_s must be > 0")


def run_traffic(
    scenario: str,
    *,
    controllers: list[bytes],
    count: int | None = None,
    share: float | None = None,
    duration_s: float,
    seed: int = 0,
    step_length: float | None = None,
    fcd_path: str | None = None,
    fcd_period_s: float | None = None,
    progress: Callable[[float], None] | None = None,
    vehicles_cap: int | None = None,
) -> dict[str, Any]:
    """Simulate ``scenario`` for ``duration_s`` with chosen vehicles driven by ``controllers``.

    Parameters
    ----------
    controllers: serialized controller artifacts (1..10); vehicles get them round robin in
        the order they are taken over.
    count: take over the first ``count`` background vehicles that appear (after the warm-up:
        the vehicles already in the network first, in SUMO's order, then each departure).
    share: instead, take over each vehicle that appears with this probability (seeded RNG).
    duration_s: measured simulation time after the scenario's warm-up.
    seed: SUMO's seed and the selection RNG's.
    step_length: dt [s] (default: the scenario's).
    fcd_path: write SUMO's FCD output here (replayable in sumo-gui and SUMO's tools).
    fcd_period_s: FCD period (default: every step up to 10 min of run, then 1 s).
    progress: called with the completed fraction (0..1) about every 1 %.
    vehicles_cap: keep at most this many entries in ``vehicles`` (aggregates use all).

    Returns ``{"metrics": {...aggregate...}, "vehicles": [...per controlled vehicle...]}``.
    """
    _check_request(controllers, count, share, duration_s)
    info = get_scenario(scenario)
    dt = float(info.step_length if step_length is None else step_length)
    if not 0.001 <= dt <= 1.0:
        raise SimulationError(f"step_length must be in [0.001, 1] s, got {dt}")
    policies = [control.load_controller(c) for c in controllers]
    sumo.claim()
    ts = sumo.load_libsumo()

    warmup = float(info.warmup)
    cmd = build_sumo_command(info, step_length=dt, seed=seed)
    # Keep jams as jams: a teleported vehicle would vanish from the metrics and the FCD.
    cmd += ["--time-to-teleport", "-1"]
    if fcd_path:
        period = fcd_period_s if fcd_period_s else (dt if duration_s <= 600 else max(dt, 1.0))
        cmd += [
            "--fcd-output", str(fcd_path),
            "--fcd-output.acceleration", "true",
            "--device.fcd.begin", repr(warmup),
            "--device.fcd.period", repr(float(period)),
        ]  # fmt: skip
    sumo.start(ts, cmd, info)
    try:
        run = TrafficRun(
            ts,
            info,
            policies,
            count=count,
            share=share,
            duration_s=float(duration_s),
            seed=int(seed),
            dt=dt,
            progress=progress,
        )
        metrics = run.run()
    finally:
        # close() flushes and closes the FCD file; never raise from here over a real error.
        with contextlib.suppress(Exception):
            ts.close()
    vehicles = [v.to_dict() for v in metrics.vehicles]
    if vehicles_cap is not None:
        vehicles = vehicles[: max(0, int(vehicles_cap))]
    return {"metrics": metrics.to_dict(), "vehicles": vehicles}
