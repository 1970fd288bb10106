"""The discrete priors' rules (reaction delay, policy weight): the population's mode as the
candidate to beat, and today's per-driver choice unchanged."""

import numpy as np

from experiments.delay_prior import RULES, choose, fold_scores, population_modes

MARGIN = 0.1


def row(driver: str, later: list[list[float]], own: list[list[float] | None]) -> dict:
    return {
        "episode": driver,
        "driver": driver,
        "values": [0.0, 0.3, 0.6],
        "later": later,
        "own": own,
    }


def test_today_keeps_the_simplest_unless_beaten_by_the_margin():
    assert choose("driver", [1.0, 0.95, 0.99], mode=2, margin=MARGIN) == 0
    assert choose("driver", [1.0, 0.85, 0.99], mode=2, margin=MARGIN) == 1
    assert choose("driver", None, mode=2, margin=MARGIN) == 0
    assert choose("simplest", [1.0, 0.1, 0.1], mode=2, margin=MARGIN) == 0


def test_the_hierarchical_rule_beats_the_populations_mode_instead():
    # the mode (index 2) is kept unless another beats it by the margin
    assert choose("hierarchical", [0.95, 1.0, 1.0], mode=2, margin=MARGIN) == 2
    assert choose("hierarchical", [0.85, 1.0, 1.0], mode=2, margin=MARGIN) == 0
    # too little held out: the mode itself
    assert choose("hierarchical", None, mode=2, margin=MARGIN) == 2
    assert choose("population", [0.1, 1.0, 1.0], mode=1, margin=MARGIN) == 1


def test_the_mode_is_the_lowest_median_and_the_margin_keeps_the_simplest():
    rows = [row(d, [[1.0, 0.95, 0.97]] * 3, [None] * 3) for d in "abc"]
    assert population_modes(rows) == [1, 1, 1]
    assert population_modes(rows, MARGIN) == [0, 0, 0]


def test_a_held_out_fold_never_sees_its_own_drivers():
    # driver "c" alone wants index 2; the others want index 1: c's fold's mode is theirs
    rows = [row(d, [[1.0, 0.5, 0.9]] * 3, [None] * 3) for d in "ab"]
    rows.append(row("c", [[1.0, 0.9, 0.1]] * 3, [None] * 3))
    rows.append(row("d", [[1.0, 0.5, 0.9]] * 3, [None] * 3))
    eps = fold_scores(rows, {"a": 0, "b": 1, "c": 2, "d": 3})
    c = next(e for e in eps if e["driver"] == "c")
    assert c["population_value"] == [0.3, 0.3, 0.3]
    assert c["scores"]["population"] == [0.9, 0.9, 0.9]
    assert set(c["scores"]) == set(RULES)
    np.testing.assert_allclose(c["scores"]["simplest"], 1.0)


def test_a_delay_row_holds_every_length_and_no_selection_on_ten_seconds(episode):
    from experiments.delay_prior import SECONDS, episode_row

    r = episode_row(episode)
    assert r["values"] == [0.0, 0.2, 0.4, 0.6]
    assert len(r["later"]) == len(r["own"]) == len(SECONDS)
    assert all(len(t) == 4 for t in r["later"])
    assert r["own"][0] is None  # 10 s: 3 s held out, below selection.min_holdout_s
    assert r["own"][2] is not None
    # an IDM recorded without a delay is driven best without one, given all of its data
    assert int(np.argmin(r["later"][2])) == 0


def test_the_population_intent_is_the_checks_choice_for_that_much_data():
    from experiments.weight_prior_population import config_for
    from service.irl.config import GBIRLConfig
    from service.irl.population import LengthChoice, PooledCentre

    pooled = PooledCentre(
        centre=np.log([10.0, 1.2, 3.0, 0.7, 0.5]),
        strength=0.3,
        textbook_score=0.2,
        pooled_score=0.3,  # not chosen on whole parts
        by_length=(LengthChoice(10.0, 17.3, "pooled", 100.0, {}, 5),),
    )
    cfg = GBIRLConfig()
    short = config_for(cfg, pooled, 10.0).reward.intent_prior
    assert short is not None and short.combine == "replace"
    assert abs(short.centre["v0"] - 10.0) < 1e-9 and short.strength == 100.0
    assert config_for(cfg, pooled, 60.0) is cfg  # the textbook prior with more data
