"""What a traffic run measures (pure numpy, no SUMO): per controlled vehicle and for the fleet.

:meth:`TrafficMetrics.to_dict` and :meth:`VehicleMetrics.to_dict` are the run's ``metrics`` and
``vehicles`` JSON, which the run routes, the stored ``metrics.json`` and the plots read: their
keys are a contract. See :mod:`service.sim.traffic` for when each sample is taken.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "MIN_HEADWAY_SPEED",
    "PERCENTILES",
    "TTC_CRITICAL_S",
    "TrafficMetrics",
    "VehicleMetrics",
    "percentiles",
    "time_to_collision",
]

PERCENTILES = (5, 25, 50, 75, 95)
MIN_HEADWAY_SPEED = 0.5  # m/s; time headways of (nearly) standing vehicles are not meaningful
TTC_CRITICAL_S = 3.0  # a common "critical" TTC threshold in traffic-safety studies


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


def _ttc_summary(values: Sequence[float]) -> dict[str, Any]:
    """TTC percentiles over the closing samples only (no mean: a nearly zero closing speed
    gives TTCs of 1e6 s that would swamp it), plus the share of them below 3 s."""
    out = percentiles(values, mean=False)
    arr = np.asarray(values, float)
    out["share_below_3s"] = float((arr < TTC_CRITICAL_S).mean()) if arr.size else None
    return out


def time_to_collision(gap: float, speed: float, leader_speed: float) -> float:
    """Seconds until the gap closes at the current speeds; infinite when not closing."""
    closing = speed - leader_speed
    return gap / closing if closing > 1e-9 else math.inf


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


@dataclass
class VehicleMetrics:
    """What one controlled vehicle did while controlled (sampled before every step)."""

    vid: str
    controller: int
    since: float
    in_network: bool = True
    steps: int = 0
    speed_sum: float = 0.0
    distance: float = 0.0
    interventions: int = 0
    collisions: int = 0
    min_ttc: float = math.inf
    min_gap: float = math.inf
    headways: list[float] = field(default_factory=list)
    ttcs: list[float] = field(default_factory=list)

    def sample(self, gap: float, speed: float, leader_speed: float, dt: float) -> None:
        """One step's state (gap NaN: no leader in range)."""
        self.steps += 1
        self.speed_sum += speed
        self.distance += speed * dt
        if math.isfinite(gap):
            self.min_gap = min(self.min_gap, gap)
            ttc = time_to_collision(gap, speed, leader_speed)
            self.min_ttc = min(self.min_ttc, ttc)
            if math.isfinite(ttc):
                self.ttcs.append(ttc)
            if speed > MIN_HEADWAY_SPEED:
                self.headways.append(gap / speed)

    def to_dict(self) -> dict[str, Any]:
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
            "min_ttc_s": _finite_or_none(self.min_ttc),
            "min_gap_m": _finite_or_none(self.min_gap),
            "median_time_headway_s": float(np.median(self.headways)) if self.headways else None,
            "in_network_at_end": self.in_network,
        }


@dataclass
class TrafficMetrics:
    """The run's aggregates: the whole fleet (sampled every ``sample_every`` steps), the
    collisions and the throughput, plus the controlled vehicles' own :class:`VehicleMetrics`.

    On a ring (``is_ring``) the speeds of the last half of the run are kept per vehicle too,
    for the stop-and-go wave measures.
    """

    scenario: str
    warmup_s: float
    step_length: float
    seed: int
    steps: int
    controllers: int
    count_edge: str
    is_ring: bool
    sample_every: int
    duration_s: float = 0.0
    vehicles_seen: int = 0
    entries: int = 0
    collisions_total: int = 0
    collisions_controlled: int = 0
    vehicles: list[VehicleMetrics] = field(default_factory=list)
    fleet_speeds: list[float] = field(default_factory=list)
    fleet_headways: list[float] = field(default_factory=list)
    fleet_ttcs: list[float] = field(default_factory=list)
    series: dict[str, list[float]] = field(default_factory=dict)
    fleet_mean_series: list[float] = field(default_factory=list)

    @property
    def wave_from(self) -> int:
        """The first step of the ring's wave window (the run's second half)."""
        return self.steps // 2

    def sample_fleet(self, k: int, speeds: dict[str, float], leaders: dict[str, tuple]) -> None:
        """Step ``k``'s whole-fleet sample: every vehicle's speed and (gap, leader speed)."""
        in_wave = self.is_ring and k >= self.wave_from
        sample: list[float] = []
        for vid, v in speeds.items():
            sample.append(v)
            g, vl = leaders[vid]
            if math.isfinite(g):
                if v > MIN_HEADWAY_SPEED:
                    self.fleet_headways.append(g / v)
                ttc = time_to_collision(g, v, vl)
                if math.isfinite(ttc):
                    self.fleet_ttcs.append(ttc)
            if in_wave:
                self.series.setdefault(vid, []).append(v)
        self.fleet_speeds.extend(sample)
        if in_wave and sample:
            self.fleet_mean_series.append(float(np.mean(sample)))

    def to_dict(self) -> dict[str, Any]:
        order, elapsed, dt = self.vehicles, self.duration_s, self.step_length
        steps_total = sum(c.steps for c in order)
        interventions = sum(c.interventions for c in order)
        ctl_speed = sum(c.speed_sum for c in order) / steps_total if steps_total else None
        ttc_min = min((c.min_ttc for c in order), default=math.inf)
        return {
            "scenario": self.scenario,
            "duration_s": elapsed,
            "warmup_s": self.warmup_s,
            "step_length": dt,
            "seed": self.seed,
            "steps": self.steps,
            "controllers": self.controllers,
            "vehicles_seen": self.vehicles_seen,
            "vehicles_controlled": len(order),
            "mean_speed": {
                "all": float(np.mean(self.fleet_speeds)) if self.fleet_speeds else None,
                "controlled": ctl_speed,
            },
            "throughput": {
                "edge": self.count_edge,
                "what": "laps (entries into the ring's start edge)" if self.is_ring else "entries",
                "vehicles": self.entries,
                "veh_per_h": self.entries * 3600.0 / elapsed if elapsed > 0 else None,
            },
            "time_headway_s": {
                "all": percentiles(self.fleet_headways),
                "controlled": percentiles([h for c in order for h in c.headways]),
            },
            "ttc_s": {
                "all": _ttc_summary(self.fleet_ttcs),
                "controlled": _ttc_summary([x for c in order for x in c.ttcs]),
                "controlled_min": _finite_or_none(ttc_min),
            },
            "collisions": {
                "total": self.collisions_total,
                "involving_controlled": self.collisions_controlled,
            },
            "interventions": {
                "total": interventions,
                "rate": interventions / steps_total if steps_total else 0.0,
                "controlled_steps": steps_total,
            },
            "fleet_sample_s": self.sample_every * dt,
            "wave": self._wave() if self.is_ring else None,
        }

    def _wave(self) -> dict[str, Any]:
        """Stop-and-go on the ring over the last half: per-vehicle speed spread, the controlled
        vehicles' own, and how much the fleet's mean speed swings."""
        series = [s for s in self.series.values() if len(s) >= 2]
        stds = [float(np.std(s)) for s in series]
        ranges = [float(np.ptp(s)) for s in series]
        ctl = [self.series.get(c.vid, []) for c in self.vehicles]
        ctl_stds = [float(np.std(s)) for s in ctl if len(s) >= 2]
        fleet_mean = self.fleet_mean_series
        dt = self.step_length
        return {
            "window_s": [round(self.wave_from * dt, 9), round(self.steps * dt, 9)],
            "speed_std_mean": float(np.mean(stds)) if stds else None,
            "speed_std_controlled": float(np.mean(ctl_stds)) if ctl_stds else None,
            "speed_range_mean": float(np.mean(ranges)) if ranges else None,
            "fleet_mean_speed_range": float(np.ptp(fleet_mean)) if len(fleet_mean) >= 2 else None,
        }
