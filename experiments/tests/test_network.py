"""The parameter-network experiment: its score, and that each predictor learns what it can."""

import numpy as np
import pytest

from experiments.network import (
    LENGTH_BINS,
    OWN_CALIBRATION,
    WEIGHT_DECAYS,
    predictions,
    table,
)
from service.irl.idm import NAMES
from service.irl.population import FEATURES, DriverSample


def _samples(drivers: int, seed: int, nonlinear: bool) -> list[DriverSample]:
    """Drivers whose whole-data IDM is a function of their features (and whose own
    calibration is that target plus noise), two lengths each."""
    rng = np.random.default_rng(seed)
    out = []
    for d in range(drivers):
        x = rng.normal(size=len(FEATURES))
        signal = np.tanh(2 * x[:5]) if nonlinear else 0.5 * x[:5]
        target = signal
        for seconds, noise in ((10.0, 1.0), (120.0, 0.1)):
            features = x.copy()
            features[OWN_CALIBRATION] = target + noise * rng.normal(size=len(NAMES))
            features[FEATURES.index("log_seconds")] = np.log(seconds)
            out.append(DriverSample(f"d{d}", features, target, seconds))
    return out


def test_the_score_is_one_for_knowing_nothing_and_zero_for_exact():
    targets = np.random.default_rng(0).normal(size=(40, len(NAMES)))
    seconds = np.full(40, 30.0)
    out = table(
        seconds, targets, {"exact": targets, "mean": np.zeros_like(targets) + targets.mean(0)}
    )
    assert out["exact"]["30 s"]["mean_relative_rmse"] == pytest.approx(0.0)
    assert out["mean"]["30 s"]["mean_relative_rmse"] == pytest.approx(1.0)
    assert set(out["exact"]) == {"30 s"}  # empty length bins are left out
    assert {label for label, _, _ in LENGTH_BINS} >= {"10 s", "30 s", "60 s", "all"}


def test_held_out_drivers_are_predicted_by_every_predictor():
    train, test = _samples(60, 1, nonlinear=True), _samples(20, 2, nonlinear=True)
    seconds, targets, predicted = predictions([(train, test)])
    assert len(seconds) == len(test) and targets.shape == (len(test), len(NAMES))
    assert set(predicted) == {"own calibration", "population mean", "ridge"} | {
        f"mlp wd={wd:g}" for wd in WEIGHT_DECAYS
    }
    scores = table(seconds, targets, predicted)
    short = {k: v["10 s"]["mean_relative_rmse"] for k, v in scores.items()}
    # with 10 s the own calibration is noise: the regression and the network do better, and
    # the network, which can bend, does better than the line on a bent relation
    assert short["ridge"] < short["own calibration"]
    assert short["mlp wd=0.001"] < short["ridge"] < short["population mean"]
