"""run_traffic in this process: controllers drive ring and highway vehicles, FCD is valid XML,
metrics are complete, the safety envelope catches a NaN controller. (libsumo: one simulation
per process; run_traffic closes it before returning, so the tests run one after another.)"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from service.errors import SimulationError
from service.irl.artifact import Controller
from service.irl.baselines.idm import IDM_DEFAULT, NAMES, UNITS
from service.sim.traffic import PERCENTILES, run_traffic

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


def idm_bytes(reaction_delay_s: float = 0.0, **override: float) -> bytes:
    params = {**IDM_DEFAULT, **override}
    controller = Controller(
        algorithm="idm_default",
        kind="idm",
        parameters={
            k: {"value": float(params[k]), "unit": u} for k, u in zip(NAMES, UNITS, strict=True)
        },
        meta={"reaction_delay_s": reaction_delay_s} if reaction_delay_s else {},
    )
    return controller.to_bytes()


def check_percentiles(dist: dict) -> None:
    assert dist["n"] > 0
    values = [dist[f"p{p}"] for p in PERCENTILES]
    assert all(v is not None and math.isfinite(v) for v in values)
    assert values == sorted(values)


def test_ring_road_five_idm_vehicles(tmp_path: Path) -> None:
    fcd = tmp_path / "fcd.xml"
    fractions: list[float] = []
    out = run_traffic(
        "ring_road",
        controllers=[idm_bytes()],
        count=5,
        duration_s=60,
        seed=0,
        fcd_path=str(fcd),
        progress=fractions.append,
    )
    metrics, vehicles = out["metrics"], out["vehicles"]
    # FCD: SUMO's format, a timestep per step, the controlled vehicles in it.
    root = ET.parse(fcd).getroot()
    assert root.tag == "fcd-export"
    steps = root.findall("timestep")
    assert len(steps) >= 590
    ids = {v.get("id") for v in steps[-1].findall("vehicle")}
    assert len(ids) == 21 and {v["id"] for v in vehicles} <= ids
    # Metrics.
    assert metrics["vehicles_controlled"] == 5 and len(vehicles) == 5
    assert metrics["vehicles_seen"] == 21
    assert metrics["collisions"]["total"] == 0
    assert metrics["interventions"]["total"] == 0
    assert abs(metrics["duration_s"] - 60.0) < 1e-6
    for v in vehicles:
        assert v["controller"] == 0 and v["steps"] == 600 and v["collisions"] == 0
        assert v["mean_speed"] > 0 and v["distance_m"] > 0 and v["in_network_at_end"]
        assert v["min_gap_m"] > 0.5
    assert metrics["mean_speed"]["all"] > 0 and metrics["mean_speed"]["controlled"] > 0
    assert metrics["throughput"]["edge"] == "e0" and metrics["throughput"]["veh_per_h"] > 0
    check_percentiles(metrics["time_headway_s"]["all"])
    check_percentiles(metrics["time_headway_s"]["controlled"])
    check_percentiles(metrics["ttc_s"]["all"])
    wave = metrics["wave"]
    assert wave is not None and wave["window_s"] == [30.0, 60.0]
    for key in ("speed_std_mean", "speed_std_controlled", "speed_range_mean"):
        assert wave[key] is not None and wave[key] >= 0
    assert fractions and fractions[-1] == 1.0 and fractions == sorted(fractions)


def test_controllers_round_robin_and_each_vehicle_obeys_its_own(tmp_path: Path) -> None:
    """Two controllers round robin; a controller with a desired speed of 2 m/s keeps its
    vehicles at or below it at every FCD step (so the command, not SUMO, drives them)."""
    fcd = tmp_path / "fcd.xml"
    out = run_traffic(
        "ring_road",
        controllers=[idm_bytes(), idm_bytes(v0=2.0)],
        count=4,
        duration_s=40,
        fcd_path=str(fcd),
    )
    slow = {v["id"] for v in out["vehicles"] if v["controller"] == 1}
    assert [v["controller"] for v in out["vehicles"]] == [0, 1, 0, 1]
    speeds: dict[str, list[float]] = {}
    for step in ET.parse(fcd).getroot().iter("timestep"):
        for veh in step.iter("vehicle"):
            speeds.setdefault(str(veh.get("id")), []).append(float(veh.get("speed", "nan")))
    assert max(max(speeds[vid]) for vid in slow) <= 2.0 + 0.01
    # The uncontrolled ring cars (maxSpeed 15) go faster where the road allows.
    assert max(max(s) for vid, s in speeds.items() if vid not in slow) > 2.5


def test_vehicles_of_a_delayed_controller_drive_with_their_reaction_time() -> None:
    """Each vehicle keeps its own delay line: 3 vehicles with a 0.4 s reaction time and one
    without share the ring; stop-and-go with the delay is still collision-free."""
    out = run_traffic(
        "ring_road",
        controllers=[idm_bytes(reaction_delay_s=0.4), idm_bytes()],
        count=4,
        duration_s=60,
    )
    assert [v["controller"] for v in out["vehicles"]] == [0, 1, 0, 1]
    assert out["metrics"]["collisions"]["total"] == 0
    assert all(v["steps"] > 0 and v["mean_speed"] > 0 for v in out["vehicles"])


def test_share_mode_on_highway() -> None:
    out = run_traffic("highway_straight", controllers=[idm_bytes()], share=0.3, duration_s=60)
    metrics = out["metrics"]
    n = metrics["vehicles_controlled"]
    assert 0 < n < metrics["vehicles_seen"]
    # Seeded: the same seed picks the same vehicles.
    again = run_traffic("highway_straight", controllers=[idm_bytes()], share=0.3, duration_s=60)
    assert [v["id"] for v in again["vehicles"]] == [v["id"] for v in out["vehicles"]]
    assert metrics["wave"] is None
    assert metrics["throughput"]["edge"] == "h1" and metrics["throughput"]["vehicles"] > 0
    assert metrics["collisions"]["total"] == 0
    check_percentiles(metrics["time_headway_s"]["all"])


def test_nan_controller_triggers_interventions_not_a_crash() -> None:
    nan = idm_bytes(v0=float("nan"))
    out = run_traffic("ring_road", controllers=[nan, idm_bytes()], count=4, duration_s=20)
    metrics = out["metrics"]
    nan_vehicles = [v for v in out["vehicles"] if v["controller"] == 0]
    good = [v for v in out["vehicles"] if v["controller"] == 1]
    assert all(v["interventions"] == v["steps"] == 200 for v in nan_vehicles)
    assert all(v["interventions"] == 0 for v in good)
    assert metrics["interventions"]["total"] == 400
    assert metrics["interventions"]["rate"] == pytest.approx(0.5)
    assert metrics["collisions"]["total"] == 0
    # SUMO drove the NaN vehicles: they still moved.
    assert all(v["distance_m"] > 1.0 for v in nan_vehicles)


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(SimulationError, match="exactly one"):
        run_traffic("ring_road", controllers=[idm_bytes()], count=2, share=0.5, duration_s=5)
    with pytest.raises(SimulationError, match="controller"):
        run_traffic("ring_road", controllers=[b"not a controller"], count=2, duration_s=5)
