"""A traffic run's metrics without SUMO: the JSON keys the run results expose (a contract) and
what each measure counts."""

from __future__ import annotations

import math

import pytest

from service.sim.traffic_metrics import (
    PERCENTILES,
    TrafficMetrics,
    VehicleMetrics,
    percentiles,
    time_to_collision,
)

DIST_KEYS = {"n", "mean", *(f"p{p}" for p in PERCENTILES)}
TTC_KEYS = {"n", *(f"p{p}" for p in PERCENTILES), "share_below_3s"}
METRICS_KEYS = [
    "scenario", "duration_s", "warmup_s", "step_length", "seed", "steps", "controllers",
    "vehicles_seen", "vehicles_controlled", "mean_speed", "throughput", "time_headway_s",
    "ttc_s", "collisions", "interventions", "fleet_sample_s", "wave",
]  # fmt: skip
VEHICLE_KEYS = [
    "id", "controller", "controlled_from_s", "steps", "mean_speed", "distance_m",
    "interventions", "intervention_rate", "collisions", "min_ttc_s", "min_gap_m",
    "median_time_headway_s", "in_network_at_end",
]  # fmt: skip


def run_metrics(*, is_ring: bool, steps: int = 10) -> TrafficMetrics:
    return TrafficMetrics(
        scenario="ring_road" if is_ring else "highway_straight",
        warmup_s=0.0,
        step_length=0.1,
        seed=0,
        steps=steps,
        controllers=1,
        count_edge="e0",
        is_ring=is_ring,
        sample_every=10,
    )


def test_vehicle_metrics_json_keys_and_values() -> None:
    v = VehicleMetrics(vid="car1", controller=0, since=0.5)
    v.sample(gap=20.0, speed=10.0, leader_speed=12.0, dt=0.1)  # opening: no TTC
    v.sample(gap=10.0, speed=10.0, leader_speed=5.0, dt=0.1)  # closing at 5 m/s: TTC 2 s
    v.sample(gap=math.nan, speed=0.2, leader_speed=math.nan, dt=0.1)  # free road
    v.interventions = 1
    out = v.to_dict()
    assert list(out) == VEHICLE_KEYS
    assert out["steps"] == 3 and out["mean_speed"] == pytest.approx(20.2 / 3)
    assert out["distance_m"] == pytest.approx(2.02)
    assert out["min_ttc_s"] == pytest.approx(2.0) and out["min_gap_m"] == 10.0
    assert out["median_time_headway_s"] == pytest.approx(1.5)  # 2 s and 1 s
    assert out["intervention_rate"] == pytest.approx(1 / 3)
    assert v.ttcs == [pytest.approx(2.0)]


def test_a_vehicle_never_near_anyone_reports_none_not_infinity() -> None:
    v = VehicleMetrics(vid="car1", controller=0, since=0.0)
    v.sample(gap=math.nan, speed=0.3, leader_speed=math.nan, dt=0.1)
    out = v.to_dict()
    assert out["min_ttc_s"] is None and out["min_gap_m"] is None
    assert out["median_time_headway_s"] is None  # standing-ish (0.3 m/s) and no leader


def test_run_metrics_json_keys_off_the_ring() -> None:
    m = run_metrics(is_ring=False)
    m.vehicles.append(VehicleMetrics(vid="car1", controller=0, since=0.0))
    m.vehicles[0].sample(10.0, 10.0, 5.0, 0.1)
    m.sample_fleet(0, {"car1": 10.0, "car2": 0.2}, {"car1": (10.0, 5.0), "car2": (5.0, 1.0)})
    m.duration_s, m.entries = 1.0, 2
    out = m.to_dict()
    assert list(out) == METRICS_KEYS
    assert set(out["time_headway_s"]["all"]) == DIST_KEYS
    assert set(out["ttc_s"]["all"]) == TTC_KEYS
    assert set(out["ttc_s"]) == {"all", "controlled", "controlled_min"}
    assert set(out["throughput"]) == {"edge", "what", "vehicles", "veh_per_h"}
    assert out["throughput"]["veh_per_h"] == pytest.approx(7200.0)
    assert out["collisions"] == {"total": 0, "involving_controlled": 0}
    assert out["interventions"] == {"total": 0, "rate": 0.0, "controlled_steps": 1}
    assert out["mean_speed"]["all"] == pytest.approx(5.1)
    # Headways only for v > 0.5 m/s (car2 stands), TTC only while closing.
    assert out["time_headway_s"]["all"]["n"] == 1 and out["ttc_s"]["all"]["n"] == 1
    assert out["ttc_s"]["controlled_min"] == pytest.approx(2.0)
    assert out["wave"] is None
    assert out["fleet_sample_s"] == pytest.approx(1.0)


def test_ring_wave_uses_the_second_half_only() -> None:
    m = run_metrics(is_ring=True, steps=10)
    m.vehicles.append(VehicleMetrics(vid="a", controller=0, since=0.0))
    no_leader = (math.nan, math.nan)
    for k, (va, vb) in enumerate([(99.0, 99.0), (1.0, 5.0), (3.0, 5.0), (1.0, 5.0)]):
        # Steps 0 and 2 fall in the first half (steps // 2 = 5) and are not in the wave.
        m.sample_fleet([0, 2, 6, 8][k], {"a": va, "b": vb}, {"a": no_leader, "b": no_leader})
    wave = m.to_dict()["wave"]
    assert wave["window_s"] == [0.5, 1.0]
    assert wave["speed_std_mean"] == pytest.approx(0.5)  # a: std(3, 1) = 1, b: 0
    assert wave["speed_std_controlled"] == pytest.approx(1.0)
    assert wave["speed_range_mean"] == pytest.approx(1.0)  # a: 2, b: 0
    assert wave["fleet_mean_speed_range"] == pytest.approx(1.0)  # means 4 and 3


def test_percentiles_ignore_non_finite_values_and_say_none_when_empty() -> None:
    out = percentiles([1.0, math.nan, math.inf, 3.0])
    assert out["n"] == 2 and out["mean"] == 2.0 and out["p50"] == 2.0
    empty = percentiles([])
    assert empty["n"] == 0 and all(empty[k] is None for k in DIST_KEYS - {"n"})


def test_time_to_collision_only_while_closing() -> None:
    assert time_to_collision(10.0, 12.0, 7.0) == pytest.approx(2.0)
    assert time_to_collision(10.0, 7.0, 7.0) == math.inf
    assert time_to_collision(10.0, 5.0, 7.0) == math.inf
