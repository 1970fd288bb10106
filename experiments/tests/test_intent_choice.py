"""The experiment that lets each driver's held-out data choose the intent's prior."""

import numpy as np
import pytest

from experiments.intent_choice import CANDIDATES, CURRENT, episode_scores, summarise
from tests.unit.irl.conftest import make_episode

from .test_margin import _with_other_validation_part


def test_the_choices_never_look_at_the_validation_part(episode):
    row = episode_scores(episode)
    assert set(row["candidates"]) == set(CANDIDATES)
    for name, c in row["candidates"].items():
        assert np.isfinite(c["spacing_rmspe"])
        # a choice picks among the current prior and its own further strengths
        allowed = {CURRENT, *CANDIDATES[name]} if name != "prior 0.3" else {CURRENT}
        assert c["strength"] in allowed
    assert row["candidates"]["prior 0"]["strength"] == 0.0
    changed = _with_other_validation_part(episode, make_episode(seed=7))
    assert episode_scores(changed)["candidates"] == row["candidates"]


def _row(scores: dict[str, float]) -> dict:
    return {
        "episode": "e",
        "candidates": {k: {"spacing_rmspe": v, "strength": CURRENT} for k, v in scores.items()},
    }


def test_a_choice_that_loses_on_one_file_is_not_recommended():
    a = dict.fromkeys(CANDIDATES, 1.0) | {"choose 0.3|0": 0.8, "choose 0.3|1|0": 0.95}
    b = dict.fromkeys(CANDIDATES, 1.0) | {"choose 0.3|0": 1.01, "choose 0.3|1|0": 0.99}
    out = summarise({"a.csv": [_row(a)], "b.csv": [_row(b)]})
    assert out["criterion_by_candidate"]["choose 0.3|0"] == pytest.approx(0.905)
    assert out["eligible"] == ["prior 0.3", "choose 0.3|1|0"]
    assert out["recommended"] == "choose 0.3|1|0"
    out = summarise({"a.csv": [_row(a)], "b.csv": [_row(dict.fromkeys(CANDIDATES, 1.0))]})
    assert out["recommended"] == "prior 0.3"
