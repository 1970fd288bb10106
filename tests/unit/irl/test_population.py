"""The population model: fitted across drivers, read back exactly, refused when malformed,
and its prior pulls a short demonstration's intent towards what the population predicts."""

from __future__ import annotations

import json

import numpy as np
import pytest

from service.bench.synthetic import idm_record, stop_and_go
from service.irl import Episode
from service.irl.baselines.idm import calibrate_by_delay
from service.irl.config import GBIRLConfig, IntentPrior
from service.irl.idm import NAMES
from service.irl.population import (
    FEATURES,
    MIN_DRIVERS,
    PopulationError,
    PopulationModel,
    driver_sample,
    fit_population,
    population_idm_config,
    summary_statistics,
)

IDM = population_idm_config()
# Drivers who differ in their time gap only: the population learns that T shows in the data.
HEADWAYS = (0.9, 1.2, 1.5, 1.8, 2.1)


def _driver(T: float, seed: int, seconds: float = 60.0) -> Episode:
    params = {"v0": 25.0, "T": T, "s0": 2.0, "a": 1.2, "b": 1.8}
    cols = idm_record(params, stop_and_go(seconds, 0.1, seed, v_max=14.0), 0.1, seed)
    return Episode.from_columns(cols, name=f"T{T}-{seed}", driver=f"T{T}")


@pytest.fixture(scope="module")
def model() -> PopulationModel:
    samples = [driver_sample(f"T{T}", [_driver(T, seed)], IDM) for T in HEADWAYS for seed in (1, 2)]
    return fit_population(samples, IDM, ridge=1.0, strength=0.01, meta={"sources": ["synthetic"]})


def test_statistics_are_finite_and_named() -> None:
    stats = summary_statistics([_driver(1.5, 3, 30.0)])
    assert stats.shape == (len(FEATURES) - len(NAMES),) and np.isfinite(stats).all()


def test_the_population_predicts_a_new_drivers_time_gap(model: PopulationModel) -> None:
    assert model.drivers == len(HEADWAYS)

    def predicted_T(T: float) -> float:
        return float(np.exp(model.prior_for([_driver(T, 9, 30.0)]).centre[NAMES.index("T")]))

    slow, quick = predicted_T(2.0), predicted_T(1.0)
    assert 0.6 < quick < slow < 3.0, (quick, slow)
    prior = model.prior_for([_driver(2.0, 9, seconds=30.0)])
    # the weight falls as the driver's data grow
    assert model.prior_for([_driver(2.0, 9, seconds=120.0)]).strength < prior.strength


def test_the_artifact_round_trips_through_json(model: PopulationModel) -> None:
    again = PopulationModel.from_dict(json.loads(json.dumps(model.to_dict())))
    features = np.linspace(0.1, 2.0, len(FEATURES))
    for a, b in zip(model.predict(features), again.predict(features), strict=True):
        np.testing.assert_array_equal(a, b)
    assert again.meta == {"sources": ["synthetic"]} and again.idm == model.idm


@pytest.mark.parametrize(
    "change",
    [
        {"version": 99},
        {"coef": [[1.0]]},
        {"residual_scale": [0.0] * len(NAMES)},
        {"intercept": [float("nan")] * len(NAMES)},
        {"features": ["speed_mean"]},
        {"strength": 1e9},
        {"idm": {"population": -1}},
    ],
)
def test_malformed_artifacts_are_refused(model: PopulationModel, change: dict) -> None:
    with pytest.raises(PopulationError):
        PopulationModel.from_dict({**model.to_dict(), **change})


def test_too_few_drivers_are_refused() -> None:
    samples = [driver_sample("one", [_driver(1.5, s, 20.0)], IDM) for s in range(MIN_DRIVERS + 1)]
    with pytest.raises(PopulationError, match=f"at least {MIN_DRIVERS} drivers"):
        fit_population(samples, IDM)


def test_the_prior_pulls_a_short_calibration_towards_its_centre(model: PopulationModel) -> None:
    short = [_driver(2.0, 11, seconds=15.0)]
    prior = model.intent_prior(short, source="pop_test")
    assert isinstance(prior, IntentPrior) and prior.source == "pop_test"
    strong = prior.model_copy(update={"strength": 10.0})
    cfg = GBIRLConfig.model_validate({"reward": {"intent_prior": strong.model_dump()}})
    from service.irl.gbirl.problem import fit_intent

    pulled = fit_intent(short, cfg)
    ((free, _, _),) = calibrate_by_delay(short, IDM, [0.0])
    centre = np.log([strong.centre[k] for k in NAMES])

    def distance(p: dict[str, float]) -> float:
        return float((((np.log([p[k] for k in NAMES]) - centre) / 1.0) ** 2).sum())

    assert distance(pulled) < distance(free)


def test_intent_prior_config_is_checked() -> None:
    good = {k: 1.0 for k in NAMES}
    with pytest.raises(ValueError, match="exactly the keys"):
        IntentPrior(centre={"v0": 1.0}, scale=good, strength=0.1)
    with pytest.raises(ValueError, match="scale"):
        IntentPrior(centre=good, scale={**good, "T": 50.0}, strength=0.1)
    with pytest.raises(ValueError):
        IntentPrior(centre=good, scale=good, strength=0.1, source="../etc")
