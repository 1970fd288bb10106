"""The ridge-check experiment: its nested choice follows the rule fixed before the run."""

from experiments.ridge_check import CHECK_ROWS, FROM_S, choose


def test_a_candidate_that_loses_at_any_length_is_never_chosen():
    assert choose({0: [0.90, 1.01], 1: [0.99, 0.98]}) == 1
    assert choose({0: [0.90, 1.01], 1: [1.02, 0.95]}) is None


def test_the_lowest_mean_ratio_wins_among_the_safe_ones():
    assert choose({0: [0.97, 1.0], 1: [0.99, 0.99], 2: [1.0, 0.96]}) == 2


def test_the_ridge_serves_only_above_the_checks_last_row():
    assert max(up_to for _, up_to in CHECK_ROWS) == FROM_S
    assert 17.0 < FROM_S < 18.0
