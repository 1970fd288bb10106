"""In-process Simulation: every scenario loads; ego control is exact; pedals, lane changes,
collisions; the ring produces stop-and-go. (libsumo: one simulation at a time per process, so
every test closes its Simulation.)"""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.errors import InvalidInput, SimulationError
from service.sim.simulation import RECORDING_COLUMNS, Simulation
from service.sim.vehicle import VehicleLimits, clip_accel, pedals_to_accel

pytestmark = pytest.mark.sumo

OBS_KEYS = {
    "t", "step", "speed", "accel", "requested_accel", "gap", "leader_id", "leader_speed",
    "lane_index", "lane_id", "edge_id", "pos", "x", "y", "angle", "collision", "done", "nearby",
}  # fmt: skip


@pytest.mark.parametrize(
    "name", ["ring_road", "highway_straight", "leader_replay", "urban_arterial", "highway_merge"]
)
def test_scenario_loads_and_steps(name: str) -> None:
    with Simulation(name, seed=1) as sim:
        obs = sim.observe()
        assert set(obs) >= OBS_KEYS
        assert obs["lane_id"] and not obs["done"]
        for _ in range(30):
            obs = sim.step(acceleration=0.3)
        for _ in range(30):
            obs = sim.step()  # SUMO's car-following drives
        assert not obs["collision"]
        assert len(obs["nearby"]) <= 16
        assert all(n["distance"] <= 100.0 + 1e-6 for n in obs["nearby"])
        rec = sim.recording()
        assert set(rec) == set(RECORDING_COLUMNS)
        assert all(len(col) == 60 for col in rec.values())


def test_acceleration_is_exact_including_limits() -> None:
    dt = 0.1
    lim = VehicleLimits(max_speed=14.0)
    rng = np.random.default_rng(3)
    with Simulation("leader_replay", ego={"depart_speed": 5.0, "limits": lim.to_dict()}) as sim:
        v = [sim.observe()["speed"]]
        req, app = [], []
        # Random requests beyond both limits, bursts to max_speed and to standstill.
        plan = list(rng.uniform(-12, 6, 300)) + [5.0] * 60 + [-10.0] * 40 + [2.0] * 20
        for a in plan:
            obs = sim.step(acceleration=float(a))
            req.append(a)
            app.append(obs["accel"])
            assert obs["requested_accel"] == a
            v.append(obs["speed"])
    v_arr, a_arr = np.array(v), np.array(app)
    assert np.max(np.abs(v_arr[1:] - v_arr[:-1] - a_arr * dt)) < 1e-6
    for vk, r, a in zip(v_arr[:-1], req, app, strict=True):
        assert a == pytest.approx(clip_accel(r, vk, dt, lim), abs=1e-12)
    assert a_arr.max() == pytest.approx(3.0) and a_arr.min() == pytest.approx(-9.0)
    assert v_arr.min() == 0.0 and v_arr.max() == pytest.approx(14.0)


def test_pedals_map_through_vehicle_module() -> None:
    with Simulation("highway_straight", ego={"depart_speed": 20.0}) as sim:
        v0 = sim.observe()["speed"]
        obs = sim.step(throttle=0.6)
        expect = pedals_to_accel(0.6, 0.0, v0)
        assert obs["requested_accel"] == pytest.approx(expect)
        assert obs["speed"] == pytest.approx(v0 + expect * 0.1, abs=1e-9)
        v1 = obs["speed"]
        obs = sim.step(brake=0.5)
        assert obs["accel"] == pytest.approx(pedals_to_accel(0.0, 0.5, v1))
        rec = sim.recording()
        assert rec["throttle"] == [0.6, None] and rec["brake"] == [None, 0.5]


def test_lane_change_applied_on_highway() -> None:
    # Start beyond the traffic that entered during warm-up so the target lanes are free (an
    # immediate lane change next to a car would be a collision, which ends the session).
    with Simulation("highway_straight", ego={"depart_speed": 25.0, "depart_pos": 3000.0}) as sim:
        lane0 = sim.observe()["lane_index"]
        assert lane0 == 1
        obs = sim.step(acceleration=0.0, lane_change=1)
        obs = sim.step(acceleration=0.0, steps=5)
        assert obs["lane_index"] == 2
        obs = sim.step(acceleration=0.0, target_lane=0)
        obs = sim.step(acceleration=0.0, steps=5)
        assert obs["lane_index"] == 0
        # Beyond the edge of the road the request is clipped to an existing lane.
        obs = sim.step(acceleration=0.0, lane_change=-1, steps=5)
        assert obs["lane_index"] == 0
        assert not obs["collision"]
        with pytest.raises(SimulationError):
            sim.step(lane_change=2)


def test_collision_is_flagged_and_ends_the_session() -> None:
    # The leader stands still 10 m ahead; the ego drives into it at 10 m/s.
    with Simulation("leader_replay", ego={"depart_speed": 10.0, "gap": 10.0},
                    leader_profile=[0.0]) as sim:  # fmt: skip
        obs = sim.observe()
        assert obs["gap"] == pytest.approx(10.0)
        for _ in range(40):
            obs = sim.step(acceleration=0.0)
            if obs["done"]:
                break
        assert obs["collision"] is True and obs["done"] is True
        assert obs["gap"] is not None and obs["gap"] < 0
        # Stepping a finished session is a no-op returning the final observation.
        assert sim.step(acceleration=0.0)["t"] == obs["t"]


def test_leader_follows_profile_and_gap_is_bumper_to_bumper() -> None:
    prof = [8.0 + 0.01 * k for k in range(100)]
    with Simulation("leader_replay", ego={"depart_speed": 8.0, "gap": 30.0},
                    leader_profile=prof) as sim:  # fmt: skip
        obs = sim.observe()
        assert obs["gap"] == pytest.approx(30.0) and obs["leader_speed"] == pytest.approx(8.0)
        for k in range(1, 100):
            obs = sim.step(acceleration=0.0)
            assert obs["leader_speed"] == pytest.approx(prof[k])
        # Both drive 8 m/s+; the leader gains 0.5*0.01*... exactly per ballistic kinematics.
        gain = sum((prof[k] + prof[k - 1]) / 2 * 0.1 for k in range(1, 100)) - 8.0 * 9.9
        assert obs["gap"] == pytest.approx(30.0 + gain, abs=1e-6)


def test_step_controlled_falls_back_on_nan() -> None:
    calls = iter([1.0, math.nan, 0.5, None, 0.0])
    with Simulation("leader_replay") as sim:
        obs = sim.step_controlled(lambda o: next(calls), steps=5)
        assert obs["interventions"] == 2
        rec = sim.recording()
        assert rec["requested_accel"] == [1.0, None, 0.5, None, 0.0]


def test_ring_road_stop_and_go_emerges() -> None:
    with Simulation("ring_road", seed=7) as sim:
        speeds = []
        for k in range(3000):  # 300 s, SUMO's model drives the ego as one of the ring cars
            obs = sim.step()
            if k >= 1800 and k % 10 == 0:
                speeds.append([n["speed"] for n in obs["nearby"]] + [obs["speed"]])
        # Still circling after 300 s (the routes repeat).
        assert not obs["done"] and obs["edge_id"].startswith(("e", ":"))
    sp = np.array(speeds)
    per_car_std = sp.std(axis=0).mean()
    assert per_car_std > 1.0, per_car_std  # waves: each car speeds up and slows down
    assert sp.min() < 1.0  # somebody (nearly) stops in the jam


def test_one_simulation_per_process_and_clear_insert_errors() -> None:
    with Simulation("leader_replay"), pytest.raises(SimulationError, match="already running"):
        Simulation("ring_road")
    # Refused insertion is reported at once, not after a minute of waiting, and as bad input
    # naming the client-chosen values (422), not as a server error.
    with pytest.raises(InvalidInput, match="ego.depart_pos or ego.depart_speed: SUMO refused"):
        Simulation("highway_straight", ego={"depart_pos": 4000.0, "depart_speed": 40.0})
    # After both, a new simulation starts fine.
    with Simulation("ring_road") as sim:
        assert sim.observe()["edge_id"] == "e0"
