"""GBIRL's holdout selection (reaction time, blend weight) and the prior on its IDM intent."""

import numpy as np
import pytest

from service.irl import fit, make_config
from service.irl.gbirl import HoldoutSelection, prefer_simplest
from service.irl.gbirl.problem import fit_intents, with_intent_prior_strength
from service.irl.gbirl.selection import further_strengths
from service.irl.idm import IDM_DEFAULT, NAMES, prior_penalty

from .conftest import make_episode

QUICK_IDM = {"iterations": 8, "population": 64, "elite": 10}
DEFAULT = np.array([IDM_DEFAULT[k] for k in NAMES])
SMALL = {
    "n_patterns": 500,
    "restarts": 2,
    "refine": 1,
    "outer_steps": 2,
    "reaction_delays_s": (0.0, 0.4),
}


def _params(res) -> np.ndarray:
    return np.array([res.controller.parameters[k]["value"] for k in NAMES])


@pytest.mark.slow
def test_the_fit_reports_the_selections_choice(episode):
    cal, _ = episode.split()
    res = fit("gbirl", [cal], SMALL)
    cfg = make_config("gbirl", SMALL)
    selection = HoldoutSelection.of([cal], cfg)
    assert selection is not None
    margin = cfg.selection.selection_margin
    delay_s = selection.delay_for(margin)
    weight = float(selection.weights[prefer_simplest(selection.weight_scores(delay_s), margin)])
    assert res.metrics["reaction_delay_s"] == delay_s
    assert res.metrics["policy_weight"] == weight
    assert res.history["reaction_delay"] == selection.delay_table
    # A margin no candidate can clear keeps the intent, without a delay.
    assert selection.delay_for(0.999) == 0.0


def test_several_episodes_hold_out_the_last_one_whole():
    first, second = make_episode(seconds=30.0, seed=1), make_episode(seconds=30.0, seed=2)
    cfg = make_config("gbirl", SMALL)
    selection = HoldoutSelection.of([first, second], cfg)
    assert selection is not None
    assert selection.firsts == [first] and selection.rests == [second]
    assert selection.last_whole
    # a whole held-out episode needs no margin (whole_episode_margin), unless told otherwise
    assert selection.margin == cfg.selection.whole_episode_margin == 0.0
    told = make_config("gbirl", {**SMALL, "whole_episode_margin": None})
    assert HoldoutSelection.of([first, second], told).margin == told.selection.selection_margin
    # one episode, or the option off: the end of each episode is held out
    split = HoldoutSelection.of(
        [first, second], make_config("gbirl", {**SMALL, "holdout_last_episode": False})
    )
    assert split is not None
    assert len(split.firsts) == len(split.rests) == 2
    assert all(len(a) < len(ep) for a, ep in zip(split.firsts, (first, second), strict=True))
    assert split.margin == cfg.selection.selection_margin == 0.1
    alone = HoldoutSelection.of([first], cfg)
    assert alone is not None and len(alone.firsts[0]) < len(first)
    assert alone.margin == cfg.selection.selection_margin


def test_a_last_episode_too_short_to_judge_falls_back_to_the_time_split():
    first, tiny = make_episode(seconds=30.0, seed=1), make_episode(seconds=0.8, seed=2)
    selection = HoldoutSelection.of([first, tiny], make_config("gbirl", SMALL))
    assert selection is not None
    assert len(selection.firsts) == 1 and len(selection.firsts[0]) < len(first)


@pytest.mark.slow
def test_a_fit_on_several_episodes_reports_the_last_episodes_choice():
    eps = [make_episode(seconds=30.0, seed=s) for s in (1, 2)]
    res = fit("gbirl", eps, SMALL)
    cfg = make_config("gbirl", SMALL)
    selection = HoldoutSelection.of(eps, cfg)
    assert selection is not None and selection.rests == eps[-1:]
    assert res.history["reaction_delay"] == selection.delay_table
    margin = cfg.selection.whole_episode_margin
    assert margin is not None and selection.margin == margin
    delay_s = selection.delay_for(margin)
    weight = float(selection.weights[prefer_simplest(selection.weight_scores(delay_s), margin)])
    assert (res.metrics["reaction_delay_s"], res.metrics["policy_weight"]) == (delay_s, weight)
    assert res.metrics["holdout_last_episode"] == 1.0
    assert res.metrics["selection_margin"] == margin
    alone = fit("gbirl", eps[:1], SMALL).metrics
    assert alone["holdout_last_episode"] == 0.0
    assert alone["selection_margin"] == cfg.selection.selection_margin


def test_other_prior_strengths_are_tried_only_on_a_long_enough_held_out_part():
    rests = [make_episode(seconds=20.0, seed=1), make_episode(seconds=20.0, seed=2)]
    defaults = make_config("gbirl", {}).selection  # the prior off is tried past a minute
    assert (defaults.intent_prior_strengths, defaults.intent_prior_min_holdout_s) == ((0.0,), 60.0)
    assert further_strengths(rests, make_config("gbirl", {})) == ()
    minute = [make_episode(seconds=35.0, seed=4), make_episode(seconds=35.0, seed=5)]
    assert further_strengths(minute, make_config("gbirl", {})) == (0.0,)  # 70 s held out
    strengths = {"intent_prior_strengths": (0.0, 0.1), "intent_prior_min_holdout_s": 0.0}
    assert further_strengths(rests, make_config("gbirl", strengths)) == (0.0, 0.1)
    gate = {**strengths, "intent_prior_min_holdout_s": 30.0}  # 40 s held out together
    assert further_strengths(rests, make_config("gbirl", gate)) == (0.0, 0.1)
    assert further_strengths(rests[:1], make_config("gbirl", gate)) == ()
    # a whole held-out episode keeps the configured prior unless asked (it loses across runs)
    assert further_strengths(rests, make_config("gbirl", gate), last_whole=True) == ()
    whole = {**gate, "intent_prior_on_whole_episode": True}
    assert further_strengths(rests, make_config("gbirl", whole), last_whole=True) == (0.0, 0.1)
    # a prior that replaces the textbook one is not moved by the textbook's strength: no rows
    own = {"centre": dict(zip(NAMES, DEFAULT, strict=True)), "scale": dict.fromkeys(NAMES, 0.5)}
    for combine, tried in (("replace", ()), ("add", (0.0, 0.1))):
        given = {**strengths, "intent_prior": {**own, "strength": 0.3, "combine": combine}}
        assert further_strengths(rests, make_config("gbirl", given)) == tried
    # the table of a gated selection has the configured prior's rows alone
    first = make_episode(seconds=30.0, seed=3)
    cfg = make_config("gbirl", {**SMALL, **gate, "reaction_delays_s": (0.0,)})
    gated = HoldoutSelection.of([first, rests[0]], cfg)
    assert gated is not None
    assert {r["intent_prior_strength"] for r in gated.delay_table} == {0.3}
    # judged on a whole episode, the table has the further prior's row only when asked
    for asked, kept in ((False, {0.3}), (True, {0.3, 0.0, 0.1})):
        cfg = make_config(
            "gbirl",
            {
                **SMALL,
                **strengths,
                "reaction_delays_s": (0.0,),
                "intent_prior_on_whole_episode": asked,
            },
        )
        whole_table = HoldoutSelection.of([first, rests[0]], cfg)
        assert whole_table is not None and whole_table.last_whole
        assert {r["intent_prior_strength"] for r in whole_table.delay_table} == kept
    with pytest.raises(ValueError):
        make_config("gbirl", {"intent_prior_min_holdout_s": -1.0})


def test_too_short_episodes_have_no_selection():
    short = make_episode(seconds=4.0)
    assert HoldoutSelection.of([short], make_config("gbirl", {})) is None


def test_too_little_held_out_gives_the_intent_alone():
    # 10 s of data hold out 3 s, under selection.min_holdout_s (5): no choice is made on them
    short = make_episode(seconds=10.0)
    res = fit("gbirl", [short], SMALL)
    assert res.metrics["policy_weight"] == 0.0 and res.metrics["reaction_delay_s"] == 0.0
    assert res.metrics["holdout_seconds"] == pytest.approx(3.0, abs=0.15)
    assert res.controller.meta["blend"]["policy_weight"] == 0.0
    assert "shrinkage" not in res.history and "reaction_delay" not in res.history
    # with the gate off the choices are made on those 3 s
    assert "shrinkage" in fit("gbirl", [short], {**SMALL, "min_holdout_s": 0.0}).history
    # too short to hold anything out: the intent with the gate on, GBIRL itself (w = 1) off
    tiny = make_episode(seconds=4.0)
    assert fit("gbirl", [tiny], SMALL).metrics["policy_weight"] == 0.0
    assert fit("gbirl", [tiny], {**SMALL, "min_holdout_s": 0.0}).metrics["policy_weight"] == 1.0
    # a minute holds out 18 s: the choices are made
    assert "shrinkage" in fit("gbirl", [make_episode(seconds=60.0)], SMALL).history


@pytest.mark.parametrize("bad", [-1.0, 3601.0])
def test_the_minimum_held_out_time_is_bounded(bad):
    with pytest.raises(ValueError):
        make_config("gbirl", {"min_holdout_s": bad})


def test_the_penalty_is_zero_at_the_textbook_parameters_and_grows_away():
    p = np.stack([DEFAULT, DEFAULT * [1, 2, 1, 1, 1], DEFAULT * [1, 2, 1, 2, 1]])
    pen = prior_penalty(p)
    assert pen[0] == 0.0 and 0 < pen[1] < pen[2]


def test_a_strong_prior_pulls_the_calibration_to_the_textbook_parameters():
    ep = make_episode("aggressive", 60.0)  # T = 0.8 s, far from the textbook 1.5 s
    free = fit("idm", [ep], QUICK_IDM)
    pulled = fit("idm", [ep], {**QUICK_IDM, "prior_strength": 10.0})
    assert free.controller.parameters["T"]["value"] == pytest.approx(0.8, abs=0.3)
    assert prior_penalty(_params(pulled)[None])[0] < prior_penalty(_params(free)[None])[0]
    t_free, t_pulled = (r.controller.parameters["T"]["value"] for r in (free, pulled))
    assert abs(t_pulled - 1.5) < abs(t_free - 1.5) - 0.2
    # no prior: the classic calibration, draw for draw
    again = fit("idm", [ep], {**QUICK_IDM, "prior_strength": 0.0})
    np.testing.assert_array_equal(_params(again), _params(free))


@pytest.mark.slow
def test_gbirl_calibrates_its_intent_with_the_prior(episode):
    cal, _ = episode.split()
    small = {
        "n_patterns": 300,
        "restarts": 1,
        "refine": 1,
        "outer_steps": 1,
        "shrinkage": "none",
        "intent_bags": 0,  # one calibration on all of it, as the baseline's
    }
    none = fit("gbirl", [cal], {**small, "intent_prior_strength": 0.0})
    strong = fit("gbirl", [cal], {**small, "intent_prior_strength": 10.0})
    # the baseline's search in GBIRL's loop and with its limit (the baseline's own defaults
    # are the reference protocol's: the leader held over a step, a <= 4 m/s^2)
    idm = fit("idm", [cal], {"leader_motion": "ballistic", "max_accel": 3.0})

    def intent(res) -> np.ndarray:
        return np.array([res.controller.meta["reward"]["intent"][k] for k in NAMES])

    np.testing.assert_allclose(intent(none), _params(idm))  # the baseline's own search
    assert prior_penalty(intent(strong)[None])[0] < prior_penalty(intent(none)[None])[0]


def test_further_intent_prior_strengths_are_held_out_candidates(episode):
    cal, _ = episode.split()
    cfg = make_config(
        "gbirl",
        {
            **SMALL,
            "reaction_delays_s": (0.0,),
            "intent_prior_strengths": (0.0, 1.0),
            "intent_prior_min_holdout_s": 0.0,  # a short test episode
        },
    )
    selection = HoldoutSelection.of([cal], cfg)
    assert selection is not None
    # the configured prior first (the simplest candidate), then each further strength
    assert [(r["reaction_delay_s"], r["intent_prior_strength"]) for r in selection.delay_table] == [
        (0.0, 0.3),
        (0.0, 0.0),
        (0.0, 1.0),
    ]
    scores = [r["holdout_spacing_rmspe"] for r in selection.delay_table]
    chosen = selection.intent_for(0.0)
    assert chosen == (0.0, selection.delay_table[int(np.argmin(scores))]["intent_prior_strength"])
    # a margin nothing clears keeps the configured prior
    assert selection.intent_for(0.999) == (0.0, 0.3)
    # a weaker prior lets the intent sit closer to its own data: further from the textbook
    pen = {
        r["intent_prior_strength"]: prior_penalty(
            np.array([[selection.intents[(0.0, r["intent_prior_strength"])][k] for k in NAMES]])
        )[0]
        for r in selection.delay_table
    }
    assert pen[1.0] <= pen[0.3] <= pen[0.0]


def test_the_intents_per_delay_and_per_strength_are_each_their_search_alone(episode):
    """The further strengths' searches run in the delays' lockstep: each as it would alone."""
    cal, _ = episode.split()
    cfg = make_config(
        "gbirl",
        {
            **SMALL,
            "reaction_delays_s": (0.0, 0.4),
            "intent_prior_strengths": (0.0, 1.0),
            "intent_prior_min_holdout_s": 0.0,
        },
    )
    selection = HoldoutSelection.of([cal], cfg)
    assert selection is not None
    firsts = selection.firsts
    for (delay_s, strength), par in selection.intents.items():
        (alone,) = fit_intents(firsts, with_intent_prior_strength(cfg, strength), [delay_s])
        assert par == alone, (delay_s, strength)
    assert len(selection.intents) == 4  # (0, 0.3), (0.4, 0.3), (0, 0), (0, 1)
    # each under its own prior and delay: four different intents
    assert len({tuple(sorted(par.items())) for par in selection.intents.values()}) == 4


@pytest.mark.slow
def test_the_fit_uses_and_reports_the_chosen_intent_prior(episode):
    cal, _ = episode.split()
    raw = {
        **SMALL,
        "intent_prior_strengths": (0.0,),
        "intent_prior_min_holdout_s": 0.0,
        "selection_margin": 0.0,
    }
    res = fit("gbirl", [cal], raw)
    selection = HoldoutSelection.of([cal], make_config("gbirl", raw))
    assert selection is not None
    delay_s, strength = selection.intent_for(0.0)
    assert res.metrics["reaction_delay_s"] == delay_s
    assert res.metrics["intent_prior_strength"] == strength
    assert res.history["reaction_delay"] == selection.delay_table


@pytest.mark.parametrize("bad", [(-0.1,), (101.0,), (0.0, 0.1, 0.2, 0.3, 0.4)])
def test_intent_prior_strengths_are_bounded(bad):
    with pytest.raises(ValueError):
        make_config("gbirl", {"intent_prior_strengths": bad})


def test_a_bagged_intent_is_the_geometric_mean_of_its_leave_one_block_out_fits(episode):
    """``intent_bags`` 5: each candidate's intent is the geometric mean of five searches, each
    on the data without one fifth, under the prior a search on that bag would have."""
    from service.irl.baselines.idm import calibrate_searches
    from service.irl.episode import without_block
    from service.irl.gbirl.problem import intent_idm_config, own_or_config_prior

    cal, _ = episode.split()
    cfg = make_config("gbirl", {"intent_bags": 5})
    one = make_config("gbirl", {"intent_bags": 0})
    (bagged, delayed) = fit_intents([cal], cfg, [0.0, 0.4])
    bags = [without_block([cal], j, 5) for j in range(5)]
    members = calibrate_searches(
        bags, intent_idm_config(one), [0.0] * 5, [own_or_config_prior(one, b) for b in bags]
    )
    for k in NAMES:
        expected = np.exp(np.mean([np.log(par[k]) for par, _, _ in members]))
        assert bagged[k] == pytest.approx(expected, rel=1e-12)
    assert bagged["max_decel"] == cfg.max_decel
    # not the fit on all of it, and the delayed candidate is its own bag's mean
    (whole,) = fit_intents([cal], one, [0.0])
    assert bagged != whole and delayed != bagged


def test_a_demonstration_too_short_to_bag_gets_the_one_fit():
    from service.irl.gbirl.problem import intent_bags

    short = make_episode(seconds=6.0)  # fifths of 1.2 s: every bag loses its first piece
    assert intent_bags([short], 5) != [[short]]  # 4.8 s pieces: still bagged
    tiny = make_episode(seconds=2.0)
    assert intent_bags([tiny], 5) == [[tiny]]
    assert intent_bags([tiny], 0) == [[tiny]] == intent_bags([tiny], 1)


@pytest.mark.parametrize("bad", [-1, 11, 2.5, "5x"])
def test_intent_bags_are_bounded(bad):
    with pytest.raises(ValueError):
        make_config("gbirl", {"intent_bags": bad})


def test_the_intent_is_bagged_only_for_demonstrations_within_the_bag_seconds():
    from service.irl.gbirl.problem import with_intent_bagging_for

    cfg = make_config("gbirl", {"intent_bags": 5, "intent_bag_seconds": (25.0, 120.0)})
    for seconds, bags in ((10.0, 0), (30.0, 5), (100.0, 5), (200.0, 0)):
        ep = make_episode(seconds=seconds)
        assert with_intent_bagging_for(cfg, [ep]).reward.intent_bags == bags, seconds
    # several runs count together: two 70-s runs are 140 s of data
    runs = [make_episode(seconds=70.0, seed=s) for s in (1, 2)]
    assert with_intent_bagging_for(cfg, runs).reward.intent_bags == 0
    with pytest.raises(ValueError):
        make_config("gbirl", {"intent_bag_seconds": (60.0, 30.0)})


def test_by_default_the_intent_is_bagged_for_25_to_120_s_of_data():
    from service.irl.gbirl.problem import with_intent_bagging_for

    cfg = make_config("gbirl", {})
    for seconds, bags in ((10.0, 0), (24.0, 0), (30.0, 5), (119.0, 5), (121.0, 0), (300.0, 0)):
        ep = make_episode(seconds=seconds)
        assert with_intent_bagging_for(cfg, [ep]).reward.intent_bags == bags, seconds


def test_a_fit_reports_how_many_calibrations_its_intent_is_the_mean_of():
    short, long = make_episode(seconds=40.0, seed=3), make_episode(seconds=150.0, seed=3)
    raw = {**SMALL, "intent_bags": 5, "intent_bag_seconds": (25.0, 120.0)}
    assert fit("gbirl", [short], raw).metrics["intent_bags"] == 5.0
    assert fit("gbirl", [long], raw).metrics["intent_bags"] == 1.0
    assert fit("gbirl", [short], {**SMALL, "intent_bags": 0}).metrics["intent_bags"] == 1.0
