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


def _row(fold, default, checked):
    episode = {
        "episode": "e",
        "driver": "d",
        "scores": {"default": default, "checked": checked, "fixed": default},
    }
    return {"fold": fold, "check": {"chosen": None}, "pooled_chosen": False, "episodes": [episode]}


def test_the_rule_adopts_only_a_choice_that_loses_nowhere_and_gains_somewhere():
    from experiments.ridge_check import summarise

    level = summarise({"a.csv": [_row(0, [0.2, 0.2, 0.2], [0.2, 0.2, 0.2])]})
    assert level["adopt_checked"] is False  # gains nothing
    gains = summarise({"a.csv": [_row(0, [0.2, 0.2, 0.2], [0.2, 0.19, 0.2])]})
    assert gains["adopt_checked"] is True
    assert gains["files"]["a.csv"]["lengths"]["30.0"]["checked"]["better_than_default"] == 1
    loses = summarise({"a.csv": [_row(0, [0.2, 0.2, 0.2], [0.2, 0.19, 0.21])]})
    assert loses["adopt_checked"] is False
