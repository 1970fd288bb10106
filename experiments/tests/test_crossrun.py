"""The experiment that asks what a fit on several runs should hold out for its choices."""

from dataclasses import replace

import numpy as np
import pytest

from experiments.crossrun import (
    INTENT,
    KINDS,
    REFERENCE,
    UNPRIORED,
    fold_scores,
    folds,
    keys,
    run_of,
    run_split,
    summarise,
)
from experiments.tests.test_margin import SMALL
from service.irl import Episode
from service.irl.config import GBIRLConfig
from tests.unit.irl.conftest import make_episode


def _ep(run: str, driver: str, seed: int, seconds: float = 40.0) -> Episode:
    ep = make_episode(seconds=seconds, seed=seed)
    return replace(ep, name=f"{run}-{driver}-{seed}", driver=driver)


def test_folds_hold_out_each_run_of_drivers_with_several_runs():
    eps = [
        _ep("part1", "A", 0),
        _ep("part1", "A", 1),
        _ep("part2", "A", 2),
        _ep("part1", "B", 3),  # one run only: no fold
    ]
    out = folds(eps)
    assert [(d, held) for d, held, _, _ in out] == [("A", "part1"), ("A", "part2")]
    _, _, train, test = out[0]
    assert [e.name for e in test] == ["part1-A-0", "part1-A-1"]
    assert [e.name for e in train] == ["part2-A-2"]
    assert run_of(eps[0]) == "part1"


def test_the_run_split_holds_out_the_last_training_run_whole():
    eps = [_ep("part3", "A", 0), _ep("part1", "A", 1), _ep("part3", "A", 2)]
    split = run_split(eps)
    assert split is not None
    firsts, rests = split
    assert [e.name for e in firsts] == ["part1-A-1"]
    assert [e.name for e in rests] == ["part3-A-0", "part3-A-2"]
    assert run_split(eps[:1]) is None


def test_a_fold_scores_every_candidate_on_every_test_episode_without_seeing_them():
    train = [_ep("part1", "A", 0), _ep("part2", "A", 1)]
    test = [_ep("part3", "A", 2), _ep("part3", "A", 3)]
    row = fold_scores(("A", "part3", train, test), margins=(0.1,), config=SMALL)
    assert set(row["choices"]) == set(keys((0.1,)))
    for choice in row["choices"].values():
        assert len(choice["spacing_rmspe"]) == 2
        assert all(np.isfinite(choice["spacing_rmspe"]))
    assert row["choices"][INTENT]["policy_weight"] == 0.0
    assert row["choices"][UNPRIORED]["intent_prior_strength"] == 0.0
    # the choices are made on the training runs alone
    other = [_ep("part3", "A", 5), _ep("part3", "A", 6)]
    again = fold_scores(("A", "part3", train, other), margins=(0.1,), config=SMALL)
    for k, v in row["choices"].items():
        if k != REFERENCE:
            assert v["reaction_delay_s"] == again["choices"][k]["reaction_delay_s"]
            assert v["policy_weight"] == again["choices"][k]["policy_weight"]


def test_the_summary_counts_each_test_episode_once():
    names = keys((0.1,))
    row = {
        "episode": "A/part1",
        "test_episodes": ["e1", "e2"],
        "choices": {k: {"spacing_rmspe": [1.0, 2.0]} for k in names},
    }
    row["choices"]["run@0.1"] = {"spacing_rmspe": [0.5, 1.0]}
    out = summarise({"a.csv": [row, {"episode": "A/part2", "skipped": "short"}]}, (0.1,))
    cands = out["files"]["a.csv"]["candidates"]
    assert cands["run@0.1"]["median_spacing_rmspe"] == pytest.approx(0.75)
    assert cands["run@0.1"]["median_ratio_to_idm_calibrated"] == pytest.approx(0.5)
    assert out["files"]["a.csv"]["skipped"] == 1
    assert out["criterion_by_candidate"][INTENT] == pytest.approx(1.0)


def test_a_run_of_some_candidates_summarises_those_alone():
    row = {
        "episode": "A/part1",
        "test_episodes": ["e1"],
        "choices": {k: {"spacing_rmspe": [1.0]} for k in (REFERENCE, "intent/300s")},
    }
    out = summarise({"a.csv": [row]}, (0.1,))
    assert set(out["criterion_by_candidate"]) == {REFERENCE, "intent/300s"}


def test_the_interval_is_narrow_when_every_fold_agrees_and_wide_when_they_split():
    def fold(ours: list[float], ref: list[float]) -> dict:
        return {
            "episode": "x",
            "test_episodes": [str(i) for i in range(len(ours))],
            "choices": {REFERENCE: {"spacing_rmspe": ref}, INTENT: {"spacing_rmspe": ours}},
        }

    same = [fold([0.9 * v, 0.9 * v], [v, v]) for v in (0.1, 0.2, 0.3, 0.4)]
    out = summarise({"a.csv": same}, (0.1,))["files"]["a.csv"]["candidates"][INTENT]
    assert out["median_ratio_ci90"] == pytest.approx([0.9, 0.9])
    assert out["median_log_ratio_per_episode"] == pytest.approx(np.log(0.9))
    split = [fold([v * f], [v]) for v, f in ((0.1, 0.5), (0.2, 1.5), (0.3, 0.5), (0.4, 1.5))]
    out = summarise({"a.csv": split}, (0.1,))["files"]["a.csv"]["candidates"][INTENT]
    lo, hi = out["median_ratio_ci90"]
    assert lo < 1.0 < hi


def test_only_the_last_kind_holds_out_the_last_episode_and_time_keeps_the_old_split():
    cfg = GBIRLConfig()
    assert cfg.selection.holdout_last_episode  # the default the experiment led to
    assert KINDS["last"].config(cfg).selection.holdout_last_episode
    assert not KINDS["time"].config(cfg).selection.holdout_last_episode
    assert KINDS["run+s"].config(cfg).selection.intent_prior_strengths == (0.1, 0.0)
    # last+0 chooses the prior on the whole held-out episode too; last+0/end, like GBIRL's
    # default, only where the end of an episode is held out; last never
    assert KINDS["last+0"].config(cfg).selection.intent_prior_on_whole_episode
    end = KINDS["last+0/end"].config(cfg).selection
    assert end.intent_prior_strengths == (0.0,) and not end.intent_prior_on_whole_episode
    assert KINDS["last"].config(cfg).selection.intent_prior_strengths == ()
