"""The length-check experiment: each choice gives the prior its rule says."""

import dataclasses

import numpy as np
import pytest

from experiments.length_check import ROWS, prior_of
from service.irl.idm import TEXTBOOK_PRIOR
from service.irl.population import LengthChoice, PooledCentre

TEXTBOOK = dataclasses.replace(TEXTBOOK_PRIOR, strength=0.3)
POOLED = PooledCentre(
    centre=np.log([10.0, 1.2, 3.0, 0.7, 0.5]),
    strength=0.3,
    textbook_score=0.3,
    pooled_score=0.2,  # chosen on whole parts
    by_length=(
        LengthChoice(*ROWS[0], "pooled", 100.0, {}, 5),  # the default's 10-s row
        LengthChoice(*ROWS[1], "textbook", 0.3, {}, 5),
    ),
)


def test_each_choice_gives_its_rules_prior():
    assert prior_of("textbook", POOLED, 10.0, TEXTBOOK) is TEXTBOOK
    for seconds in (10.0, 30.0, 100.0):
        whole = prior_of("whole", POOLED, seconds, TEXTBOOK)
        np.testing.assert_array_equal(whole.centre, POOLED.centre)
        assert whole.strength == 0.3
    assert prior_of("by_length", POOLED, 10.0, TEXTBOOK).strength == 100.0
    assert prior_of("by_length", POOLED, 30.0, TEXTBOOK) is TEXTBOOK
    assert prior_of("by_length", POOLED, 100.0, TEXTBOOK).strength == 0.3
    # the default's rows only: the 30-s row is not among them
    assert prior_of("rows_10", POOLED, 10.0, TEXTBOOK).strength == 100.0
    rows_10 = prior_of("rows_10", POOLED, 30.0, TEXTBOOK)
    np.testing.assert_array_equal(rows_10.centre, POOLED.centre)
    assert rows_10.strength == 0.3


def test_the_length_table_compares_every_choice_with_the_reference():
    from experiments.length_check import length_table

    eps = [
        {"scores": {"base": [1.0, 2.0], "other": [0.5, 2.0]}},
        {"scores": {"base": [3.0, 2.0], "other": [3.0, 4.0]}},
    ]
    table = length_table(eps, (10.0, "all"), "base", "base")
    assert table["10.0"]["other"] == {
        "median_spacing_rmspe": 1.75,
        "median_ratio_to_base": 1.75 / 2.0,
        "better_than_base": 1,
        "worse_than_base": 0,
        "median_log_ratio_to_base": pytest.approx(np.log(0.5) / 2),
        "mean_log_ratio_to_base": pytest.approx(np.log(0.5) / 2),
    }
    assert table["all"]["other"]["worse_than_base"] == 1
    assert table["all"]["base"]["median_ratio_to_base"] == 1.0
