"""The real-data benchmark's paired comparison with calibrated IDM, episode by episode."""

from __future__ import annotations

import math

import pytest

from service.bench.realdata import paired_with_reference


def _row(**scores: float) -> dict[str, dict[str, float]]:
    return {name: {"spacing_rmspe": value} for name, value in scores.items()}


def test_each_episode_is_compared_with_itself() -> None:
    per = [
        _row(gbirl=0.10, idm_calibrated=0.20),
        _row(gbirl=0.30, idm_calibrated=0.15),
        _row(gbirl=0.18, idm_calibrated=0.20),
    ]
    out = paired_with_reference(per, ["gbirl", "idm_calibrated"])
    assert set(out) == {"gbirl"}  # the reference is not compared with itself
    g = out["gbirl"]
    assert (g["episodes"], g["better"], g["worse"]) == (3, 2, 1)
    assert g["ratio_of_medians"] == pytest.approx(0.18 / 0.20)
    logs = sorted([math.log(0.5), math.log(2.0), math.log(0.9)])
    assert g["median_log_ratio"] == pytest.approx(logs[1])
    assert g["mean_log_ratio"] == pytest.approx(sum(logs) / 3)


def test_the_two_headlines_can_disagree() -> None:
    # Better on most episodes by a little, much worse on a few: the ratio of medians says worse,
    # the paired median says better. This is why the benchmark reports both.
    per = [_row(gbirl=0.95 * r, idm_calibrated=r) for r in (0.1, 0.2, 0.3)]
    per += [_row(gbirl=0.5, idm_calibrated=0.21), _row(gbirl=0.6, idm_calibrated=0.22)]
    g = paired_with_reference(per, ["gbirl"])["gbirl"]
    assert g["ratio_of_medians"] > 1 and g["median_log_ratio"] < 0


def test_rows_without_both_scores_are_left_out() -> None:
    per = [_row(gbirl=0.1, idm_calibrated=0.2), _row(gbirl=0.1), _row(idm_calibrated=0.3)]
    assert paired_with_reference(per, ["gbirl"])["gbirl"]["episodes"] == 1
    assert paired_with_reference([_row(idm_calibrated=0.3)], ["gbirl"]) == {}
