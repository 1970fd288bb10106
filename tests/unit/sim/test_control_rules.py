"""The driving rules that sessions and traffic runs share (service.sim.control), without SUMO:
the safety envelope, the set-speed rule, the speed-mode hand-over, the leader look-ahead,
controller loading and the reaction-delay line."""

from __future__ import annotations

import math
import pickle
from typing import Any

import numpy as np
import pytest

from service.errors import SimulationError
from service.irl.artifact import Controller
from service.irl.baselines.idm import IDM_DEFAULT, NAMES, UNITS
from service.sim import control
from service.sim.control import Pilot

DT = 0.1


def idm_controller(reaction_delay_s: float = 0.0) -> Controller:
    return Controller(
        algorithm="idm_default",
        kind="idm",
        parameters={
            k: {"value": float(IDM_DEFAULT[k]), "unit": u}
            for k, u in zip(NAMES, UNITS, strict=True)
        },
        meta={"reaction_delay_s": reaction_delay_s} if reaction_delay_s else {},
    )


class SpeedEcho:
    """A controller whose answer is the speed it was shown: reveals which observation it saw."""

    def __init__(self, reaction_delay_s: float) -> None:
        self.reaction_delay_s = reaction_delay_s

    def act_batch(self, gap: Any, speed: Any, leader_speed: Any, prev_accel: Any) -> np.ndarray:
        return np.atleast_1d(np.asarray(speed, float))


class FakeVehicles:
    """Records the calls a rule makes on SUMO's vehicle domain."""

    def __init__(self, leader: Any = None) -> None:
        self.calls: list[tuple[Any, ...]] = []
        self.leader = leader

    def setSpeedMode(self, vid: str, mode: int) -> None:  # noqa: N802 - SUMO's name
        self.calls.append(("setSpeedMode", vid, mode))

    def setSpeed(self, vid: str, speed: float) -> None:  # noqa: N802 - SUMO's name
        self.calls.append(("setSpeed", vid, speed))

    def getLeader(self, vid: str, dist: float) -> Any:  # noqa: N802 - SUMO's name
        self.calls.append(("getLeader", vid, dist))
        return self.leader


# ---------------------------------------------------------------- the safety envelope
def test_envelope_has_nothing_to_guard_without_a_leader() -> None:
    for gap, leader_speed in [(None, None), (math.nan, math.nan), (None, 5.0), (3.0, None)]:
        assert not control.would_collide(gap, 30.0, leader_speed, 3.0, DT)


def test_envelope_refuses_a_step_that_ends_inside_the_minimum_gap() -> None:
    # Same speeds: the gap stays 0.6 m, above the 0.5 m floor.
    assert not control.would_collide(0.6, 10.0, 10.0, 0.0, DT)
    # Closing at 1 m/s: 0.55 m becomes 0.45 m after the step.
    assert control.MIN_SAFE_GAP_M == 0.5
    assert control.would_collide(0.55, 10.0, 9.0, 0.0, DT)
    # Even an opening gap is refused while it is still below the floor after the step.
    assert control.would_collide(0.3, 10.0, 10.5, 0.0, DT)


def test_envelope_threshold_is_the_time_to_collision_after_the_step() -> None:
    assert control.TTC_THRESHOLD_S == 1.0
    # 20 m/s behind a 10 m/s leader: 11 m becomes exactly 10 m, TTC exactly 1 s -> allowed.
    assert not control.would_collide(11.0, 20.0, 10.0, 0.0, DT)
    # 10.9 m becomes 9.9 m: TTC 0.99 s -> the step goes to SUMO.
    assert control.would_collide(10.9, 20.0, 10.0, 0.0, DT)
    # Braking hard in that step keeps the TTC above 1 s (19.1 m/s, 9.945 m): allowed.
    assert not control.would_collide(10.9, 20.0, 10.0, -9.0, DT)
    # Accelerating into it is refused earlier: 11 m with +3 m/s² closes faster.
    assert control.would_collide(11.0, 20.0, 10.0, 3.0, DT)


def test_envelope_predicts_a_stop_not_reversing() -> None:
    # At 0.5 m/s a -100 m/s² request stops the car within the step (next speed 0); it does not
    # drive back away from a standing leader: 0.52 m shrinks to 0.495 m -> refused.
    assert control.would_collide(0.52, 0.5, 0.0, -100.0, DT)
    assert not control.would_collide(0.6, 0.5, 0.0, -100.0, DT)  # 0.575 m


# ---------------------------------------------------------------- the set-speed rule
def test_next_speed_is_v_plus_a_dt() -> None:
    assert control.next_speed(10.0, 2.0, DT) == 10.0 + 2.0 * DT
    assert control.next_speed(10.0, -3.0, 0.5) == 8.5


def test_next_speed_never_goes_negative() -> None:
    assert control.next_speed(0.1, -5.0, DT) == 0.0
    # Rounding at a stop (-1e-17) must not reach SUMO: setSpeed(<0) would release the car.
    tiny = control.next_speed(0.3, -3.0, DT)
    assert tiny >= 0.0 and math.copysign(1.0, tiny) == 1.0


def test_next_speed_caps_at_the_vehicles_top_speed_only_when_given() -> None:
    assert control.next_speed(14.9, 3.0, DT, max_speed=15.0) == 15.0
    assert control.next_speed(14.9, 3.0, DT) == pytest.approx(15.2)


def test_speed_mode_hand_over() -> None:
    veh = FakeVehicles()
    control.set_speed_mode(veh, "v1", manual=True)
    assert veh.calls == [("setSpeedMode", "v1", control.SPEED_MODE_MANUAL)]
    veh.calls.clear()
    control.set_speed_mode(veh, "v1", manual=False)
    assert veh.calls == [("setSpeedMode", "v1", control.SPEED_MODE_SUMO), ("setSpeed", "v1", -1.0)]
    assert (control.SPEED_MODE_MANUAL, control.SPEED_MODE_SUMO) == (0, 31)


# ---------------------------------------------------------------- the leader look-ahead
def test_leader_ahead_turns_sumos_gap_into_bumper_to_bumper() -> None:
    veh = FakeVehicles(leader=("car7", 10.0))
    assert control.leader_ahead(veh, "v1", 2.5) == ("car7", 12.5)
    assert veh.calls == [("getLeader", "v1", control.LEADER_LOOKAHEAD)]
    assert control.LEADER_LOOKAHEAD == 250.0


@pytest.mark.parametrize("answer", [None, ("", -1.0)])
def test_free_road_has_no_leader(answer: Any) -> None:
    assert control.leader_ahead(FakeVehicles(leader=answer), "v1", 2.5) is None


# ---------------------------------------------------------------- controller loading
def test_load_controller_round_trips_and_refuses_garbage() -> None:
    ctrl = control.load_controller(idm_controller(0.4).to_bytes())
    assert isinstance(ctrl, Controller) and ctrl.reaction_delay_s == 0.4
    with pytest.raises(SimulationError, match="cannot load the controller"):
        control.load_controller(b"not a controller")


# ---------------------------------------------------------------- the delay line
def test_pilot_acts_on_what_its_driver_perceived_delay_steps_ago() -> None:
    pilot = Pilot(SpeedEcho(reaction_delay_s=0.3), DT)  # type: ignore[arg-type]
    assert pilot.delay_steps == 3
    seen = [pilot({"gap": 20.0, "speed": float(k), "leader_speed": 10.0, "accel": 0.0})
            for k in range(8)]  # fmt: skip
    # The first observation is what the driver found; from then on the line lags 3 steps.
    assert seen == [0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 4.0]


def test_pilot_reset_forgets_what_was_seen() -> None:
    pilot = Pilot(SpeedEcho(reaction_delay_s=0.2), DT)  # type: ignore[arg-type]
    for k in range(5):
        pilot.perceive((20.0, float(k), 10.0, 0.0))
    pilot.reset()
    # Afresh: the state found at the hand-back, not the speeds from before it.
    assert [pilot.perceive((20.0, 50.0 + k, 10.0, 0.0))[1] for k in range(3)] == [50, 50, 50]


def test_pilot_without_delay_passes_the_observation_through() -> None:
    pilot = Pilot(idm_controller(), DT)
    observation = (20.0, 12.0, 10.0, 0.0)
    assert pilot.delay_steps == 0 and pilot.perceive(observation) is observation


def test_pilot_on_a_session_observation_equals_the_controller_on_the_delayed_state() -> None:
    ctrl = idm_controller(reaction_delay_s=0.2)
    pilot = Pilot(ctrl, DT)
    states = [(25.0 - k, 12.0 + 0.1 * k, 11.0, 0.05 * k) for k in range(6)]
    for k, (gap, speed, leader_speed, accel) in enumerate(states):
        got = pilot({"gap": gap, "speed": speed, "leader_speed": leader_speed, "accel": accel})
        assert got == pytest.approx(ctrl.act(*states[max(0, k - 2)]), abs=1e-12)
    # No leader (None) is a free road for the controller, as its own act() reads it.
    free = Pilot(idm_controller(), DT)
    no_leader = {"gap": None, "speed": 12.0, "leader_speed": None, "accel": 0.0}
    assert free(no_leader) == pytest.approx(idm_controller().act(None, 12.0, None, 0.0))


def test_pilot_travels_to_a_worker_with_its_line() -> None:
    pilot = Pilot(SpeedEcho(reaction_delay_s=0.1), DT)  # type: ignore[arg-type]
    pilot.perceive((20.0, 1.0, 10.0, 0.0))
    pilot.perceive((20.0, 2.0, 10.0, 0.0))
    copy = pickle.loads(pickle.dumps(pilot))
    assert copy.perceive((20.0, 3.0, 10.0, 0.0))[1] == 2.0
