"""The experiment that chose the strength of GBIRL's intent prior on calibration data only."""

import numpy as np
import pandas as pd
import pytest

from experiments.intent_prior import STRENGTHS, episode_scores, run, summarise
from experiments.margin import MARGINS
from service.irl.config import GBIRLConfig
from tests.unit.irl.conftest import make_episode

from .test_margin import _with_other_validation_part


def test_the_prior_benchmark_never_looks_at_the_validation_part(episode):
    row = episode_scores(episode, strengths=(0.0, 0.1))
    assert set(row["strengths"]) == {"0", "0.1"}
    assert all(np.isfinite(c["spacing_rmspe"]) for c in row["strengths"].values())
    changed = _with_other_validation_part(episode, make_episode(seed=7))
    assert episode_scores(changed, strengths=(0.0, 0.1))["strengths"] == row["strengths"]


def _row(name: str, scores: dict[str, float]) -> dict:
    return {"episode": name, "strengths": {k: {"spacing_rmspe": v} for k, v in scores.items()}}


def test_the_recommended_strength_has_the_lowest_median_ratio_and_ties_go_weaker():
    rows = {
        "a.csv": [
            _row("a1", {"0": 1.0, "0.1": 0.8, "0.3": 0.9}),
            _row("a2", {"0": 2.0, "0.1": 1.8, "0.3": 2.0}),
            _row("a3", {"0": 3.0, "0.1": 3.3, "0.3": 3.0}),
        ],
        "b.csv": [
            _row("b1", {"0": 1.0, "0.1": 1.0, "0.3": 1.0}),
            {"episode": "b2", "skipped": "too short"},
        ],
    }
    out = summarise(rows, strengths=(0.0, 0.1, 0.3))
    a = out["files"]["a.csv"]["candidates"]["0.1"]
    assert a["median_spacing_rmspe"] == pytest.approx(1.8)
    assert a["median_ratio_to_no_prior"] == pytest.approx(0.9)
    assert (a["better_than_no_prior"], a["worse_than_no_prior"]) == (2, 1)
    assert out["files"]["b.csv"]["skipped"] == 1
    assert out["criterion_by_strength"]["0.1"] == pytest.approx((0.9 + 1.0) / 2)
    assert out["recommended_strength"] == 0.1
    tie = summarise({"b.csv": rows["b.csv"]}, strengths=(0.0, 0.1, 0.3))
    assert tie["recommended_strength"] == 0.0


def test_the_benchmark_runs_over_files_in_worker_processes(tmp_path):
    """``python -m experiments intent-prior``'s JSON, end to end on two small files (one worker)."""
    paths = []
    for name, persona in (("a.csv", "aggressive"), ("b.csv", "cautious")):
        ep = make_episode(persona, seed=2)
        frame = pd.DataFrame(
            {"t": ep.t, "speed": ep.speed, "gap": ep.gap, "leader_speed": ep.leader_speed}
        )
        frame.insert(0, "episode_id", f"{persona}-run")
        frame.insert(0, "driver_id", persona)
        frame.to_csv(tmp_path / name, index=False)
        paths.append(str(tmp_path / name))
    messages: list[str] = []
    out = run(paths, workers=1, progress=messages.append)
    assert out["benchmark"] == "intent-prior"
    assert out["strengths"] == list(STRENGTHS)
    assert out["criterion_by_strength"]["0"] == 1.0
    assert all(np.isfinite(c) for c in out["criterion_by_strength"].values())
    assert out["recommended_strength"] in STRENGTHS
    assert all(f["episodes"] == 1 and f["skipped"] == 0 for f in out["files"].values())
    assert set(out["per_episode"]) == set(out["files"]) == {"a.csv", "b.csv"}
    assert [row["episode"] for rows in out["per_episode"].values() for row in rows] == [
        "aggressive-run",
        "cautious-run",
    ]
    assert len(messages) == 2 and messages[0].startswith("[1/2] aggressive-run: 0 ")


def test_the_defaults_are_candidates_their_benchmarks_can_choose():
    cfg = GBIRLConfig()
    assert cfg.reward.intent_prior_strength in STRENGTHS
    assert cfg.selection.selection_margin in MARGINS
