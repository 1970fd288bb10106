"""The spaces every dataset and environment states: stable, and what the format allows."""

from __future__ import annotations

import numpy as np

from service.domain import demo_format, spaces


def test_the_spaces_are_the_documented_boxes() -> None:
    observation, action = spaces.observation_space(), spaces.action_space()
    assert observation.shape == (len(spaces.EGO_OBSERVATION),) == (5,)
    assert action.shape == (1,)
    assert observation.dtype == action.dtype == np.float64
    # Every value a valid demonstration holds fits the boxes.
    assert (
        action.low[0] == -demo_format.MAX_ABS_ACCEL and action.high[0] == demo_format.MAX_ABS_ACCEL
    )
    assert observation.high[0] == demo_format.MAX_SPEED
    assert observation.low[0] == -demo_format.NEGATIVE_SPEED_TOLERANCE


def test_observations_mark_no_leader_and_invert() -> None:
    obs = spaces.ego_observation(
        np.array([10.0, 11.0]), np.array([20.0, np.nan]), np.array([9.0, np.nan]), [0.0, 0.5]
    )
    np.testing.assert_array_equal(obs[0], [10.0, 20.0, 9.0, 1.0, 0.0])
    np.testing.assert_array_equal(obs[1], [11.0, spaces.NO_LEADER_GAP, 11.0, 0.0, 0.5])
    assert all(spaces.observation_space().contains(row) for row in obs)
    back = spaces.split_observation(obs)
    np.testing.assert_array_equal(back["gap"], [20.0, np.nan])
    np.testing.assert_array_equal(back["leader_speed"], [9.0, np.nan])
    np.testing.assert_array_equal(back["prev_accel"], [0.0, 0.5])
    # A session's scalar observation (gap None -> NaN) is one row.
    assert spaces.ego_observation(5.0, np.nan, np.nan, 0.0).shape == (1, 5)
