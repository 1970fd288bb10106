"""Controllers in traffic: several SUMO vehicles driven by personal controllers. Runs INSIDE a job
process.

One libsumo simulation per process (see :mod:`service.sim.simulation`); libsumo is imported
lazily in :func:`run_traffic` so that importing this module (e.g. the API validating a request)
never loads SUMO.

How a controlled vehicle is driven
----------------------------------
Exactly like a session's ego: every step its controller computes an acceleration from
(gap, speed, leader speed, previous acceleration), and the vehicle's next speed is set with
``setSpeedMode(v, 0)`` + ``setSpeed(v, max(0, v + a*dt))`` under the ballistic update. The
vehicle's action step is set to the simulation step on take-over: background vTypes may have a
longer one (ring_road: 0.5 s, a human reaction delay) and SUMO only applies speed commands at
action points, so without this a command would be held for several steps.

The safety envelope is the session's (:data:`TTC_THRESHOLD_S`, :data:`MIN_SAFE_GAP_M`): a NaN
answer, a predicted time to collision below 1 s or a gap below 0.5 m after the step hands *that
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
last edge of the scenario's ego route), every step.

Collisions use ``--collision.action warn`` (from :func:`build_sumo_command`) so the run goes on;
a collision is counted once when a (collider, victim) pair starts overlapping. Teleporting is
off (``--time-to-teleport -1``) so a jam stays a jam instead of vehicles vanishing.
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from service.errors import SimulationError
from service.sim.scenarios import get_scenario
from service.sim.simulation import (
    MIN_SAFE_GAP_M,
    SPEED_MODE_MANUAL,
    SPEED_MODE_SUMO,
    TTC_THRESHOLD_S,
    build_sumo_command,
)

__all__ = ["run_traffic", "PERCENTILES", "FLEET_SAMPLE_S", "MAX_CONTROLLERS"]

PERCENTILES = (5, 25, 50, 75, 95)
FLEET_SAMPLE_S = 1.0  # period of the whole-fleet samples (controlled vehicles: every step)
LEADER_LOOKAHEAD = 250.0  # m; beyond it a vehicle has no leader (free road)
MIN_HEADWAY_SPEED = 0.5  # m/s; time headways of (nearly) standing vehicles are not meaningful
MAX_CONTROLLERS = 10
TTC_CRITICAL_S = 3.0  # a common "critical" TTC threshold in traffic-safety studies


def _libsumo() -> Any:
    from service.sim.simulation import _libsumo as load  # noqa: PLC0415 - lazy on purpose

    return load()


def _load(data: bytes) -> Any:
    from service.irl.artifact import Controller  # noqa: PLC0415 - pure numpy, only when run

    try:
        return Controller.from_bytes(bytes(data))
    except ValueError as exc:
        raise SimulationError(f"cannot load controller: {exc}") from exc


def percentiles(values: Sequence[float] | np.ndarray, *, mean: bool = True) -> dict[str, Any]:
    """``{"n", "mean", "p5", ..., "p95"}`` of the finite values (None when there are none)."""
    arr = np.asarray(values, float)
    arr = arr[np.isfinite(arr)]
    out: dict[str, Any] = {"n": int(arr.size)}
    if mean:
        out["mean"] = float(arr.mean()) if arr.size else None
    qs = np.percentile(arr, PERCENTILES) if arr.size else [None] * len(PERCENTILES)
    for p, q in zip(PERCENTILES, qs, strict=True):
        out[f"p{p}"] = None if q is None else float(q)
    return out


@dataclass
class _Controlled:
    """Bookkeeping of one controlled vehicle."""

    vid: str
    controller: int
    max_speed: float
    min_gap: float
    since: float
    active: bool = True
    manual: bool | None = None  # current speed mode (None: not yet set)
    prev_accel: float = 0.0
    steps: int = 0
    speed_sum: float = 0.0
    distance: float = 0.0
    interventions: int = 0
    collisions: int = 0
    min_ttc: float = math.inf
    min_gap_seen: float = math.inf
    headways: list[float] = field(default_factory=list)
    ttcs: list[float] = field(default_factory=list)
    # What its driver perceived: an ObservationDelay with the controller's reaction delay.
    perceived: Any = None

    def public(self) -> dict[str, Any]:
        return {
            "id": self.vid,
            "controller": self.controller,
            "controlled_from_s": self.since,
            "steps": self.steps,
            "mean_speed": self.speed_sum / self.steps if self.steps else None,
            "distance_m": self.distance,
            "interventions": self.interventions,
            "intervention_rate": self.interventions / self.steps if self.steps else 0.0,
            "collisions": self.collisions,
            "min_ttc_s": self.min_ttc if math.isfinite(self.min_ttc) else None,
            "min_gap_m": self.min_gap_seen if math.isfinite(self.min_gap_seen) else None,
            "median_time_headway_s": float(np.median(self.headways)) if self.headways else None,
            "in_network_at_end": self.active,
        }


def _ttc_summary(values: Sequence[float]) -> dict[str, Any]:
    """TTC percentiles over the closing samples only (no mean: a nearly zero closing speed
    gives TTCs of 1e6 s that would swamp it), plus the share of them below 3 s."""
    out = percentiles(values, mean=False)
    arr = np.asarray(values, float)
    out["share_below_3s"] = float((arr < TTC_CRITICAL_S).mean()) if arr.size else None
    return out


def _ttc(gap: float, speed: float, leader_speed: float) -> float:
    closing = speed - leader_speed
    return gap / closing if closing > 1e-9 else math.inf


def _would_collide(gap: float, speed: float, leader_speed: float, accel: float, dt: float) -> bool:
    """The session's envelope (:meth:`Simulation._would_collide`), on one vehicle's state."""
    if not math.isfinite(gap):
        return False
    next_speed = max(0.0, speed + accel * dt)
    next_gap = gap + (leader_speed - 0.5 * (speed + next_speed)) * dt
    if next_gap < MIN_SAFE_GAP_M:
        return True
    closing = next_speed - leader_speed
    return closing > 0 and next_gap / closing < TTC_THRESHOLD_S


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
    info = get_scenario(scenario)
    dt = float(info.step_length if step_length is None else step_length)
    if not 0.001 <= dt <= 1.0:
        raise SimulationError(f"step_length must be in [0.001, 1] s, got {dt}")
    policies = [_load(c) for c in controllers]

    from service.sim import simulation as sim_module  # noqa: PLC0415

    active = sim_module._ACTIVE
    if active is not None and not active.closed:
        raise SimulationError("a Simulation is already running in this process (libsumo: one)")
    ts = _libsumo()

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
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            ts.start(cmd)
    except Exception as exc:
        raise SimulationError(f"SUMO failed to load scenario {info.name!r}: {exc}") from exc
    try:
        return _loop(
            ts,
            info,
            policies,
            count=count,
            share=share,
            duration_s=float(duration_s),
            seed=int(seed),
            dt=dt,
            warmup=warmup,
            progress=progress,
            vehicles_cap=vehicles_cap,
        )
    finally:
        # close() flushes and closes the FCD file; never raise from here over a real error.
        with contextlib.suppress(Exception):
            ts.close()


def _loop(
    ts: Any,
    info: Any,
    policies: list[Any],
    *,
    count: int | None,
    share: float | None,
    duration_s: float,
    seed: int,
    dt: float,
    warmup: float,
    progress: Callable[[float], None] | None,
    vehicles_cap: int | None,
) -> dict[str, Any]:
    from service.irl.episode import ObservationDelay, delay_steps  # noqa: PLC0415 (numpy only)

    veh, sim = ts.vehicle, ts.simulation
    rng = np.random.default_rng(seed)
    is_ring = "ring" in info.tags
    route = list(info.ego.route)
    count_edge = route[0] if is_ring else route[-1]

    # Warm-up (unmeasured), then one step so that vehicles departing at t=0 are in the network.
    if warmup > 0:
        ts.simulationStep(warmup)
    ts.simulationStep()
    t_start = sim.getTime()
    n_steps = max(1, int(round(duration_s / dt)))
    sample_every = max(1, int(round(FLEET_SAMPLE_S / dt)))

    controlled: dict[str, _Controlled] = {}
    order: list[_Controlled] = []
    min_gaps: dict[str, float] = {}
    pending = list(veh.getIDList())
    on_count_edge = set(ts.edge.getLastStepVehicleIDs(count_edge))
    entries = 0
    colliding_pairs: set[tuple[str, str]] = set()
    collisions_total = 0
    collisions_controlled = 0
    fleet_speeds: list[float] = []
    fleet_headways: list[float] = []
    fleet_ttcs: list[float] = []
    # Ring-road waves: per-vehicle speed series over the last half, and the fleet mean speed.
    half_from = n_steps // 2
    series: dict[str, list[float]] = {}
    fleet_mean_series: list[float] = []
    seen: set[str] = set(pending)
    last_report = -1

    def min_gap(vid: str) -> float:
        g = min_gaps.get(vid)
        if g is None:
            g = min_gaps[vid] = float(veh.getMinGap(vid))
        return g

    def leader_of(vid: str) -> tuple[float, float]:
        """(bumper-to-bumper gap, leader speed); NaN, NaN without a leader in range."""
        lead = veh.getLeader(vid, LEADER_LOOKAHEAD)
        if lead and lead[0]:
            # SUMO measures from the follower's front bumper + minGap.
            return float(lead[1]) + min_gap(vid), float(veh.getSpeed(lead[0]))
        return math.nan, math.nan

    for k in range(n_steps):
        t = sim.getTime()
        # --- take over newly appeared vehicles
        for vid in pending:
            if count is not None:
                take = len(order) < count
            else:
                assert share is not None
                take = bool(rng.random() < share)
            if not take:
                continue
            c = _Controlled(
                vid=vid,
                controller=len(order) % len(policies),
                max_speed=float(veh.getMaxSpeed(vid)),
                min_gap=min_gap(vid),
                since=round(t - t_start, 9),
            )
            c.perceived = ObservationDelay(
                delay_steps(getattr(policies[c.controller], "reaction_delay_s", 0.0), dt)
            )
            veh.setActionStepLength(vid, dt)
            controlled[vid] = c
            order.append(c)
        pending = []

        # --- controlled vehicles: state, one act_batch per controller, the envelope, apply
        live = [c for c in order if c.active]
        if live:
            speeds = np.empty(len(live))
            gaps = np.empty(len(live))
            lspeeds = np.empty(len(live))
            for i, c in enumerate(live):
                speeds[i] = veh.getSpeed(c.vid)
                gaps[i], lspeeds[i] = leader_of(c.vid)
            accels = np.full(len(live), np.nan)
            prev = np.array([c.prev_accel for c in live])
            # Each controller acts on what its vehicle's driver perceived (reaction delay); the
            # envelope and the metrics below use the current state.
            perceived = np.stack([gaps, speeds, lspeeds, prev], axis=1)
            for i, c in enumerate(live):
                if c.perceived.steps:
                    perceived[i] = c.perceived.delayed(tuple(perceived[i]))
            idx_by_ctl: dict[int, list[int]] = {}
            for i, c in enumerate(live):
                idx_by_ctl.setdefault(c.controller, []).append(i)
            for ci, idx in idx_by_ctl.items():
                ix = np.asarray(idx)
                with np.errstate(all="ignore"):
                    accels[ix] = policies[ci].act_batch(*perceived[ix].T)
            for i, c in enumerate(live):
                v, g, vl, a = float(speeds[i]), float(gaps[i]), float(lspeeds[i]), float(accels[i])
                c.steps += 1
                c.speed_sum += v
                c.distance += v * dt
                if math.isfinite(g):
                    c.min_gap_seen = min(c.min_gap_seen, g)
                    ttc = _ttc(g, v, vl)
                    c.min_ttc = min(c.min_ttc, ttc)
                    if math.isfinite(ttc):
                        c.ttcs.append(ttc)
                    if v > MIN_HEADWAY_SPEED:
                        c.headways.append(g / v)
                if not math.isfinite(a) or _would_collide(g, v, vl, a, dt):
                    c.interventions += 1
                    if c.manual is not False:
                        veh.setSpeedMode(c.vid, SPEED_MODE_SUMO)
                    veh.setSpeed(c.vid, -1.0)  # hand the speed back to the car-following model
                    c.manual = False
                    c.prev_accel = math.nan  # measured after the step
                else:
                    if c.manual is not True:
                        veh.setSpeedMode(c.vid, SPEED_MODE_MANUAL)
                        c.manual = True
                    # max(0, .): a negative speed would hand control back to SUMO.
                    nxt = min(max(0.0, v + a * dt), c.max_speed)
                    veh.setSpeed(c.vid, nxt)
                    c.prev_accel = (nxt - v) / dt
            speeds_before = {c.vid: float(speeds[i]) for i, c in enumerate(live)}
        else:
            speeds_before = {}

        # --- whole-fleet sample (before the step, same instant as the controlled reads)
        if k % sample_every == 0:
            ids = veh.getIDList()
            sample: list[float] = []
            for vid in ids:
                v = float(veh.getSpeed(vid))
                sample.append(v)
                g, vl = leader_of(vid)
                if math.isfinite(g):
                    if v > MIN_HEADWAY_SPEED:
                        fleet_headways.append(g / v)
                    ttc = _ttc(g, v, vl)
                    if math.isfinite(ttc):
                        fleet_ttcs.append(ttc)
                if is_ring and k >= half_from:
                    series.setdefault(vid, []).append(v)
            fleet_speeds.extend(sample)
            if is_ring and k >= half_from and sample:
                fleet_mean_series.append(float(np.mean(sample)))

        ts.simulationStep()

        # --- after the step: departures, arrivals, measured accelerations, collisions, counts
        for vid in sim.getDepartedIDList():
            if vid not in seen:
                seen.add(vid)
                pending.append(vid)
        for vid in sim.getArrivedIDList():
            gone = controlled.get(vid)
            if gone is not None:
                gone.active = False
        for vid, v0 in speeds_before.items():
            c = controlled[vid]
            if c.active and math.isnan(c.prev_accel):
                c.prev_accel = (float(veh.getSpeed(vid)) - v0) / dt
        pairs = {(col.collider, col.victim) for col in sim.getCollisions()}
        for collider, victim in pairs - colliding_pairs:
            collisions_total += 1
            hit = False
            for vid in (collider, victim):
                party = controlled.get(vid)
                if party is not None:
                    party.collisions += 1
                    hit = True
            collisions_controlled += int(hit)
        colliding_pairs = pairs
        now_on = set(ts.edge.getLastStepVehicleIDs(count_edge))
        entries += len(now_on - on_count_edge)
        on_count_edge = now_on

        if progress is not None:
            pct = (100 * (k + 1)) // n_steps
            if pct != last_report:
                last_report = pct
                progress((k + 1) / n_steps)

    elapsed = sim.getTime() - t_start
    steps_total = sum(c.steps for c in order)
    interventions = sum(c.interventions for c in order)
    ctl_speed = sum(c.speed_sum for c in order) / steps_total if steps_total else None
    metrics: dict[str, Any] = {
        "scenario": info.name,
        "duration_s": elapsed,
        "warmup_s": warmup,
        "step_length": dt,
        "seed": seed,
        "steps": n_steps,
        "controllers": len(policies),
        "vehicles_seen": len(seen),
        "vehicles_controlled": len(order),
        "mean_speed": {
            "all": float(np.mean(fleet_speeds)) if fleet_speeds else None,
            "controlled": ctl_speed,
        },
        "throughput": {
            "edge": count_edge,
            "what": "laps (entries into the ring's start edge)" if is_ring else "entries",
            "vehicles": entries,
            "veh_per_h": entries * 3600.0 / elapsed if elapsed > 0 else None,
        },
        "time_headway_s": {
            "all": percentiles(fleet_headways),
            "controlled": percentiles([h for c in order for h in c.headways]),
        },
        "ttc_s": {
            "all": _ttc_summary(fleet_ttcs),
            "controlled": _ttc_summary([x for c in order for x in c.ttcs]),
            "controlled_min": min((c.min_ttc for c in order), default=math.inf),
        },
        "collisions": {"total": collisions_total, "involving_controlled": collisions_controlled},
        "interventions": {
            "total": interventions,
            "rate": interventions / steps_total if steps_total else 0.0,
            "controlled_steps": steps_total,
        },
        "fleet_sample_s": sample_every * dt,
        "wave": None,
    }
    if not math.isfinite(metrics["ttc_s"]["controlled_min"]):
        metrics["ttc_s"]["controlled_min"] = None
    if is_ring:
        stds = [float(np.std(s)) for s in series.values() if len(s) >= 2]
        ranges = [float(np.ptp(s)) for s in series.values() if len(s) >= 2]
        ctl_stds = [float(np.std(series[c.vid])) for c in order if len(series.get(c.vid, [])) >= 2]
        metrics["wave"] = {
            "window_s": [round(half_from * dt, 9), round(n_steps * dt, 9)],
            "speed_std_mean": float(np.mean(stds)) if stds else None,
            "speed_std_controlled": float(np.mean(ctl_stds)) if ctl_stds else None,
            "speed_range_mean": float(np.mean(ranges)) if ranges else None,
            "fleet_mean_speed_range": float(np.ptp(fleet_mean_series))
            if len(fleet_mean_series) >= 2
            else None,
        }
    vehicles = [c.public() for c in order]
    if vehicles_cap is not None:
        vehicles = vehicles[: max(0, int(vehicles_cap))]
    return {"metrics": metrics, "vehicles": vehicles}
