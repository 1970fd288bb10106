"""Does a neural parameter network predict a driver's IDM better than the population's ridge?

    python -m experiments network --data A.csv --data B.csv [--limit N] [--json]

The population model's regression (``service.irl.population``) is the thesis's parameter
network in its smallest form: linear, from a dozen statistics of a demonstration and the IDM
calibrated on it alone, to the IDM that all of the driver's data pin down. The issue asks how
much a real network adds. This measures the part a network can change, the prediction itself,
on exactly the population benchmark's samples (each episode's calibration part, its first 70 %,
plays the whole episode; samples from prefixes of its first 80 % of 10 s, 30 s, 60 s and all of
it; the target calibrated on all of the 70 %), scored on drivers the regression never saw
(grouped 5-fold by driver, the benchmark's folds). The benchmark's test parts are never read.

Per parameter and length of data, the error is the RMSE of the predicted log parameter over
the held-out drivers' samples, divided by the spread of the targets (1: no better than knowing
nothing about the driver; 0: exact). Predictors:

* ``own calibration``: the sample's own prior-free calibration (what a driver's data alone say);
* ``population mean``: the training drivers' mean target;
* ``ridge``: the population model's regression (its default ridge);
* ``mlp wd=W``: an ensemble of small MLPs (two tanh layers of 16, five seeds, full-batch Adam,
  weight decay W) on the same standardised features and targets.

This is an offline measurement of the prediction, not of closed-loop driving: a predictor that
wins here still has to win as a prior in ``persona bench population``'s CV before it could be a
default. Several weight decays are reported; picking the best row after seeing them is
optimistic, so a network counts as better only if every row or the middle one is.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from service.bench.population import GroupedPopulation
from service.bench.realdata import load_episodes, select
from service.irl.idm import NAMES
from service.irl.population import (
    DEFAULT_RIDGE,
    FEATURES,
    DriverSample,
    fit_population,
    population_idm_config,
)

CALIBRATION_FRACTION = 0.7  # the realdata protocol's split
INNER_FRACTION = 0.8  # the population benchmark's: samples from the first 80 % of the 70 %
WEIGHT_DECAYS = (1e-3, 1e-2, 1e-1)
HIDDEN = 16
ENSEMBLE = 5
STEPS = 1500
LENGTH_BINS = (("10 s", 0.0, 20.0), ("30 s", 20.0, 45.0), ("60 s", 45.0, 90.0), ("all", 90.0, 1e9))
OWN_CALIBRATION = [FEATURES.index(f"log_calibrated_{k}") for k in NAMES]


def _mlp_predict(
    X: np.ndarray, Y: np.ndarray, X_new: np.ndarray, weight_decay: float, seed: int
) -> np.ndarray:
    """An ensemble of small MLPs fitted on standardised (X, Y); predictions for ``X_new``."""
    import torch

    torch.set_num_threads(1)  # a tiny full-batch net: threads cost more than they give
    mean, scale = X.mean(0), np.where(X.std(0) > 1e-9, X.std(0), 1.0)
    y_mean, y_scale = Y.mean(0), np.where(Y.std(0) > 1e-9, Y.std(0), 1.0)
    x = torch.tensor((X - mean) / scale, dtype=torch.float64)
    y = torch.tensor((Y - y_mean) / y_scale, dtype=torch.float64)
    x_new = torch.tensor((X_new - mean) / scale, dtype=torch.float64)
    out = np.zeros((len(X_new), Y.shape[1]))
    for member in range(ENSEMBLE):
        torch.manual_seed(seed * 1000 + member)
        net = torch.nn.Sequential(
            torch.nn.Linear(X.shape[1], HIDDEN),
            torch.nn.Tanh(),
            torch.nn.Linear(HIDDEN, HIDDEN),
            torch.nn.Tanh(),
            torch.nn.Linear(HIDDEN, Y.shape[1]),
        ).double()
        opt = torch.optim.Adam(net.parameters(), lr=1e-2, weight_decay=weight_decay)
        for _ in range(STEPS):
            opt.zero_grad()
            loss = ((net(x) - y) ** 2).mean()
            loss.backward()
            opt.step()
        with torch.no_grad():
            out += net(x_new).numpy()
    return y_mean + out / ENSEMBLE * y_scale


def predictions(
    samples_by_fold: Sequence[tuple[list[DriverSample], list[DriverSample]]], seed: int = 0
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Per held-out sample (all folds together): its seconds, target, and every predictor's
    prediction, from ``(training samples, held-out samples)`` per fold."""
    idm = population_idm_config()
    seconds, targets = [], []
    predicted: dict[str, list[np.ndarray]] = {}
    for train, test in samples_by_fold:
        X = np.array([s.features for s in train])
        Y = np.array([s.target for s in train])
        X_new = np.array([s.features for s in test])
        model = fit_population(train, idm, ridge=DEFAULT_RIDGE)
        rows = {
            "own calibration": X_new[:, OWN_CALIBRATION],
            "population mean": np.repeat(Y.mean(0, keepdims=True), len(test), 0),
            "ridge": np.array([model.predict(x)[0] for x in X_new]),
        }
        for wd in WEIGHT_DECAYS:
            rows[f"mlp wd={wd:g}"] = _mlp_predict(X, Y, X_new, wd, seed)
        for name, p in rows.items():
            predicted.setdefault(name, []).append(p)
        seconds += [s.seconds for s in test]
        targets += [s.target for s in test]
    return (
        np.array(seconds),
        np.array(targets),
        {k: np.concatenate(v) for k, v in predicted.items()},
    )


def table(
    seconds: np.ndarray, targets: np.ndarray, predicted: dict[str, np.ndarray]
) -> dict[str, Any]:
    """Per predictor and length bin: the RMSE per parameter over the targets' spread, and its
    mean over the parameters."""
    spread = np.where(targets.std(0) > 1e-9, targets.std(0), 1.0)
    out: dict[str, Any] = {}
    for name, p in predicted.items():
        out[name] = {}
        for label, lo, hi in LENGTH_BINS:
            mask = (seconds >= lo) & (seconds < hi)
            if not mask.any():
                continue
            rel = np.sqrt(((p[mask] - targets[mask]) ** 2).mean(0)) / spread
            out[name][label] = {
                "samples": int(mask.sum()),
                "relative_rmse": {k: float(v) for k, v in zip(NAMES, rel, strict=True)},
                "mean_relative_rmse": float(rel.mean()),
            }
    return out


def run(
    data: Sequence[str],
    *,
    limit: int | None = None,
    seed: int = 0,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """The comparison on every file, in order (``workers`` is accepted for the command line's
    sake and unused)."""
    started = time.perf_counter()
    files: dict[str, Any] = {}
    for path in data:
        eps = select(load_episodes(path), limit, seed)
        cals = [ep.split(CALIBRATION_FRACTION)[0] for ep in eps]
        # the textbook centre: no pooled centres to compute, only the samples are used
        grouped = GroupedPopulation(
            cals, fraction=INNER_FRACTION, seed=seed, strength=0.0, centre="textbook"
        )
        samples = [s for group in grouped.episode_samples for s in group]
        fold = [grouped.fold_of[s.driver] for s in samples]
        folds = [
            (
                [s for s, f in zip(samples, fold, strict=True) if f != k],
                [s for s, f in zip(samples, fold, strict=True) if f == k],
            )
            for k in sorted(set(fold))
        ]
        secs, targets, predicted = predictions(folds, seed)
        name = path.replace("\\", "/").rsplit("/", 1)[-1]
        files[name] = {
            "episodes": len(eps),
            "drivers": len(grouped.fold_of),
            "samples": int(len(secs)),
            "predictors": table(secs, targets, predicted),
        }
        if progress:
            progress(f"{name}: {len(secs)} samples in {time.perf_counter() - started:.0f} s")
    return {
        "experiment": "parameter network: the prediction of a held-out driver's IDM",
        "protocol": "grouped-kfold-driver, 5 folds, inside the calibration parts",
        "score": "RMSE of the log parameter over the targets' spread (1: knowing nothing)",
        "weight_decays": list(WEIGHT_DECAYS),
        "files": files,
        "seconds": round(time.perf_counter() - started, 1),
    }
