"""Pure pieces of evaluations: metrics, the personalisation matrix, the plots."""

from __future__ import annotations

import numpy as np
import pytest

from service import plots
from service.domain.evaluations import personalisation
from service.sim import metrics


def test_ks_distance() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(0, 1, 4000)
    assert metrics.ks_distance(a, a) == 0.0
    assert metrics.ks_distance(a, rng.normal(0, 1, 4000)) < 0.05
    assert metrics.ks_distance(a, a + 10) == pytest.approx(1.0)


def test_min_ttc_and_rmspe() -> None:
    gap = np.array([10.0, 8.0, 6.0])
    speed = np.array([10.0, 12.0, 10.0])
    leader = np.array([10.0, 10.0, 10.0])
    assert metrics.min_ttc(gap, speed, leader) == pytest.approx(4.0)
    assert metrics.min_ttc(gap, leader, leader) == float("inf")
    assert metrics.spacing_rmspe(gap, gap) == 0.0
    assert metrics.spacing_rmspe(gap * 1.1, gap) == pytest.approx(0.1)
    assert metrics.speed_rmse(speed + 1, speed) == pytest.approx(1.0)


def test_personalisation_counts_own_wins_per_algorithm() -> None:
    scores = {
        ("cA", "A"): [0.05],
        ("cA", "B"): [0.30],
        ("cB", "A"): [0.20],
        ("cB", "B"): [0.08],
        ("iA", "A"): [0.10],
        ("iA", "B"): [0.09],  # an idm controller of A: loses on B's data
        ("iB", "A"): [0.12],
        ("iB", "B"): [0.11],
    }
    owners = {"cA": "A", "cB": "B", "iA": "A", "iB": "B"}
    algos = {"cA": "gbirl", "cB": "gbirl", "iA": "idm", "iB": "idm"}
    result = personalisation(scores, owners, algos, ["A", "B"])
    assert result["pairs"] == 4
    # gbirl wins both pairs; idm wins on A's data (0.10 < 0.12), loses on B's (0.11 > 0.09).
    assert result["own_controller_win_rate"] == pytest.approx(3 / 4)
    assert result["own_controller_win_rate_by_algorithm"] == {"gbirl": 1.0, "idm": 0.5}
    assert np.asarray(result["spacing_rmspe"]).shape == (4, 2)


@pytest.mark.slow
def test_plots_are_png() -> None:
    t = np.arange(50) * 0.1
    run = {"speed": np.ones(50), "gap": np.full(50, 10.0), "accel": np.zeros(50)}
    images = [
        plots.trajectories(t, {**run, "leader_speed": np.ones(50)}, {"gbirl": run}, title="x"),
        plots.training_history([1.0, 0.5, 0.2], [{"T": 1.0}, {"T": 1.2}, {"T": 1.3}], title="x"),
        plots.weight_history([[1.0, 2.0], [1.1, 2.1]], title="x"),
        plots.personalisation_matrix(np.eye(2), ["a", "b"], ["A", "B"], metric="m"),
    ]
    assert all(image.startswith(b"\x89PNG") for image in images)
