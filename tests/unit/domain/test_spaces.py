"""The spaces every dataset and environment states (defined once, in the client): stable, and
what the server's demonstration format allows."""

from __future__ import annotations

import numpy as np
from persona_client import spaces

from service.domain import demo_format
from service.sim.vehicle import VehicleLimits


def test_the_spaces_are_the_documented_boxes() -> None:
    observation, action = spaces.observation_space(), spaces.action_space()
    assert observation.shape == (len(spaces.EGO_OBSERVATION),) == (5,)
    assert action.shape == (1,)
    assert observation.dtype == action.dtype == np.float64
    # The action box is the default ego's limits, as a session defines them.
    limits = VehicleLimits()
    assert (action.low[0], action.high[0]) == (-limits.max_decel, limits.max_accel)


def test_the_observation_bounds_are_the_demonstration_formats() -> None:
    """The client cannot import the server: the two copies of the bounds are kept equal here,
    so every value a valid demonstration holds fits the observation box."""
    observation = spaces.observation_space()
    assert observation.high[0] == demo_format.MAX_SPEED
    assert observation.low[0] == -demo_format.NEGATIVE_SPEED_TOLERANCE
    assert observation.high[1] == demo_format.MAX_GAP == spaces.NO_LEADER_GAP
    assert observation.high[4] == demo_format.MAX_ABS_ACCEL == -observation.low[4]


def test_observations_mark_no_leader_and_invert() -> None:
    obs = spaces.ego_observations(
        np.array([10.0, 11.0]), np.array([20.0, np.nan]), np.array([9.0, np.nan]), [0.0, 0.5]
    )
    np.testing.assert_array_equal(obs[0], [10.0, 20.0, 9.0, 1.0, 0.0])
    np.testing.assert_array_equal(obs[1], [11.0, spaces.NO_LEADER_GAP, 11.0, 0.0, 0.5])
    assert all(spaces.observation_space().contains(row) for row in obs)
    back = spaces.split_observations(obs)
    np.testing.assert_array_equal(back["gap"], [20.0, np.nan])
    np.testing.assert_array_equal(back["leader_speed"], [9.0, np.nan])
    np.testing.assert_array_equal(back["prev_accel"], [0.0, 0.5])
    # A session's observation (gap None) is the same row as a demonstration's (gap NaN).
    session = {"speed": 11.0, "gap": None, "leader_speed": None, "accel": 0.5}
    np.testing.assert_array_equal(spaces.ego_observation(session), obs[1])
    assert spaces.ego_observations(5.0, np.nan, np.nan, 0.0).shape == (1, 5)


def test_reading_the_spaces_module_needs_no_gymnasium() -> None:
    import subprocess
    import sys

    probe = (
        "import sys; sys.modules['gymnasium'] = None; "
        "from persona_client import spaces; "
        "print(spaces.ego_observations(1.0, 2.0, 3.0, 0.0).shape)"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "(1, 5)"
