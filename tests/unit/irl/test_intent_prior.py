"""The prior on GBIRL's IDM intent, and the benchmark that chooses its strength on
calibration data only."""

import numpy as np
import pandas as pd
import pytest

from service.bench.intent_prior import STRENGTHS, episode_scores, run, summarise
from service.bench.margin import MARGINS
from service.irl import fit
from service.irl.baselines.idm import IDM_DEFAULT, NAMES, prior_penalty
from service.irl.config import GBIRLConfig

from .conftest import make_episode
from .test_margin import _with_other_validation_part

QUICK_IDM = {"iterations": 8, "population": 64, "elite": 10}
DEFAULT = np.array([IDM_DEFAULT[k] for k in NAMES])


def _params(res) -> np.ndarray:
    return np.array([res.controller.parameters[k]["value"] for k in NAMES])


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


def test_gbirl_calibrates_its_intent_with_the_prior(episode):
    cal, _ = episode.split()
    small = {
        "n_patterns": 300,
        "restarts": 1,
        "refine": 1,
        "outer_steps": 1,
        "shrinkage": "none",
    }
    none = fit("gbirl", [cal], {**small, "intent_prior_strength": 0.0})
    strong = fit("gbirl", [cal], {**small, "intent_prior_strength": 10.0})
    idm = fit("idm", [cal], {})

    def intent(res) -> np.ndarray:
        return np.array([res.controller.meta["reward"]["intent"][k] for k in NAMES])

    np.testing.assert_allclose(intent(none), _params(idm))  # the baseline's own search
    assert prior_penalty(intent(strong)[None])[0] < prior_penalty(intent(none)[None])[0]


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
    """``persona bench intent-prior``'s JSON, end to end on two small files (one worker)."""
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
    assert cfg.intent_prior_strength in STRENGTHS
    assert cfg.selection_margin in MARGINS
