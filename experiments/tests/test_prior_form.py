"""The experiment that compares the forms of the intent's prior on calibration data only."""

import numpy as np
import pytest

from experiments.prior_form import CANDIDATES, episode_scores, key, summarise
from tests.unit.irl.conftest import make_episode

from .test_margin import _with_other_validation_part

SOME = (("additive", 0.0, None), ("additive", 0.3, None), ("relative", 3.0, 60.0))


def test_the_forms_never_look_at_the_validation_part(episode):
    row = episode_scores(episode, candidates=SOME)
    assert set(row["priors"]) == {"additive:0", "additive:0.3", "relative:3/60s"}
    assert all(np.isfinite(c["spacing_rmspe"]) for c in row["priors"].values())
    changed = _with_other_validation_part(episode, make_episode(seed=7))
    assert episode_scores(changed, candidates=SOME)["priors"] == row["priors"]


def _row(scores: dict[str, float]) -> dict:
    return {"episode": "e", "priors": {k: {"spacing_rmspe": v} for k, v in scores.items()}}


def test_a_prior_that_loses_on_one_file_is_not_recommended():
    cands = (
        ("additive", 0.0, None),
        ("additive", 0.3, None),
        ("relative", 5.0, None),
        ("relative", 30.0, 60.0),
    )
    a = {"additive:0": 1.0, "additive:0.3": 0.9, "relative:5": 0.89, "relative:30/60s": 0.5}
    b = {"additive:0": 1.0, "additive:0.3": 0.9, "relative:5": 0.88, "relative:30/60s": 0.95}
    # relative:30/60s has the lowest criterion but loses to the default on b.csv
    out = summarise({"a.csv": [_row(a)], "b.csv": [_row(b)]}, candidates=cands)
    assert out["criterion_by_prior"]["relative:30/60s"] == pytest.approx(0.725)
    assert out["eligible"] == ["additive:0.3", "relative:5"]
    assert out["recommended_prior"] == "relative:5"
    # when nothing beats the default everywhere, the default stays
    b_worse = {**b, "relative:5": 0.95}
    out = summarise({"a.csv": [_row(a)], "b.csv": [_row(b_worse)]}, candidates=cands)
    assert out["recommended_prior"] == "additive:0.3"


def test_the_candidates_include_the_default_and_no_prior():
    keys = [key(c) for c in CANDIDATES]
    assert keys[:2] == ["additive:0", "additive:0.3"] and len(set(keys)) == len(keys)
