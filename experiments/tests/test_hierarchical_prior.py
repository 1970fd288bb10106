"""The hierarchical-prior experiment: each driver counts once, and the widths are floored."""

import numpy as np

from experiments.hierarchical_prior import BASELINE, candidates, spread
from service.irl.idm import TEXTBOOK_PRIOR
from service.irl.population import MIN_SCALE


def test_a_driver_with_several_episodes_counts_once():
    one = np.zeros(5)
    mean, sd = spread({"a": [one, one + 2.0], "b": [one + 3.0]})  # a's mean is 1, b's 3
    np.testing.assert_allclose(mean, 2.0)
    np.testing.assert_allclose(sd, np.sqrt(2.0))


def test_the_spread_is_floored():
    same = np.full(5, 0.7)
    _, sd = spread({"a": [same], "b": [same], "c": [same]})
    np.testing.assert_array_equal(sd, MIN_SCALE)


def test_the_baseline_is_gbirl_solos_intent_prior():
    priors = candidates(np.zeros(5), np.ones(5), np.full(5, 0.2))
    np.testing.assert_array_equal(priors[BASELINE].centre, TEXTBOOK_PRIOR.centre)
    np.testing.assert_array_equal(priors[BASELINE].scale, TEXTBOOK_PRIOR.scale)
    assert priors[BASELINE].strength == 0.3
    np.testing.assert_array_equal(priors["mean_eb@1"].centre, 1.0)
    np.testing.assert_array_equal(priors["pooled_eb@1"].scale, 0.2)
