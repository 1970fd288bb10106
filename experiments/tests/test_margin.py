"""The experiment that chose GBIRL's selection margin on calibration data only."""

import numpy as np
import pytest

from experiments.margin import INTENT, CachedSelection, episode_scores, summarise
from service.irl import Episode, fit, make_config
from tests.unit.irl.conftest import make_episode

SMALL = {
    "n_patterns": 500,
    "restarts": 2,
    "refine": 1,
    "outer_steps": 2,
    "reaction_delays_s": (0.0, 0.4),
}


def test_the_cached_selection_makes_the_fits_choice(episode):
    cal, _ = episode.split()
    res = fit("gbirl", [cal], SMALL)
    cfg = make_config("gbirl", SMALL)
    selection = CachedSelection.of([cal], cfg)
    assert selection is not None
    delay_s, weight = selection.choose(cfg.selection.selection_margin)
    assert res.metrics["reaction_delay_s"] == delay_s
    assert res.metrics["policy_weight"] == weight
    assert res.history["reaction_delay"] == selection.delay_table
    # A margin no candidate can clear keeps the intent, without a delay.
    assert selection.choose(0.999) == (0.0, 0.0)


def _with_other_validation_part(ep: Episode, other: Episode) -> Episode:
    """``ep`` with everything after its calibration part replaced by ``other``'s data."""
    m = int(0.7 * len(ep))
    cols = {
        "t": ep.t,
        **{
            k: np.concatenate([getattr(ep, k)[:m], getattr(other, k)[m : len(ep)]])
            for k in ("speed", "gap", "leader_speed", "accel")
        },
    }
    return Episode.from_columns(cols, name=ep.name, driver=ep.driver)


def test_the_margin_benchmark_never_looks_at_the_validation_part(episode):
    row = episode_scores(episode, margins=(0.0, 0.05), config=SMALL)
    assert set(row["choices"]) == {INTENT, "0", "0.05"}
    assert row["choices"][INTENT]["policy_weight"] == 0.0
    assert row["choices"][INTENT]["reaction_delay_s"] == 0.0
    assert all(np.isfinite(c["spacing_rmspe"]) for c in row["choices"].values())
    changed = _with_other_validation_part(episode, make_episode(seed=7))
    again = episode_scores(changed, margins=(0.0, 0.05), config=SMALL)
    assert again["choices"] == row["choices"]


def _row(name: str, scores: dict[str, float]) -> dict:
    return {"episode": name, "choices": {k: {"spacing_rmspe": v} for k, v in scores.items()}}


def test_the_recommended_margin_has_the_lowest_median_ratio_and_ties_go_larger():
    rows = {
        "a.csv": [
            _row("a1", {INTENT: 1.0, "0": 0.8, "0.02": 0.9, "0.05": 1.0}),
            _row("a2", {INTENT: 2.0, "0": 2.4, "0.02": 1.8, "0.05": 2.0}),
            _row("a3", {INTENT: 3.0, "0": 3.0, "0.02": 2.7, "0.05": 3.0}),
        ],
        "b.csv": [
            _row("b1", {INTENT: 1.0, "0": 1.0, "0.02": 1.0, "0.05": 1.0}),
            {"episode": "b2", "skipped": "too short"},
        ],
    }
    out = summarise(rows, margins=(0.0, 0.02, 0.05))
    a = out["files"]["a.csv"]["margins"]
    assert a["0.02"]["median_spacing_rmspe"] == pytest.approx(1.8)
    assert a["0.02"]["median_ratio_to_intent"] == pytest.approx(0.9)
    assert (a["0"]["better_than_intent"], a["0"]["worse_than_intent"]) == (1, 1)
    assert out["files"]["b.csv"]["skipped"] == 1
    assert out["criterion_by_margin"]["0.02"] == pytest.approx((0.9 + 1.0) / 2)
    assert out["recommended_margin"] == 0.02
    # equal criteria: the larger, more conservative margin
    tie = summarise({"b.csv": rows["b.csv"]}, margins=(0.0, 0.02, 0.05))
    assert tie["recommended_margin"] == 0.05
