"""The population model: fitted across drivers from samples at several lengths, read back
exactly, refused when malformed or old, guarded outside its training span, and its prior,
added to the textbook one, pulls a short demonstration's intent towards what the population
predicts (and at strength 0 changes nothing)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from service.bench.synthetic import idm_record, stop_and_go
from service.irl import Episode
from service.irl.baselines.idm import calibrate_by_delay
from service.irl.config import GBIRLConfig, IntentPrior
from service.irl.gbirl.problem import fit_intent, fit_intents, intent_prior
from service.irl.idm import HI, LO, NAMES, TEXTBOOK_PRIOR, IDMPrior
from service.irl.population import (
    CHECK_ROWS,
    CHECK_STRENGTHS,
    FEATURES,
    GUARD_SD,
    MIN_DRIVERS,
    STATISTICS,
    DriverSample,
    LengthChoice,
    PopulationError,
    PopulationModel,
    as_intent_prior,
    batched_samples,
    data_seconds,
    driver_features,
    driver_samples,
    first_seconds,
    fit_population,
    pooled_centre,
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
    samples = [
        s
        for T in HEADWAYS
        for seed in (1, 2)
        for s in driver_samples(f"T{T}", [_driver(T, seed)], IDM)
    ]
    return fit_population(samples, IDM, ridge=1.0, strength=0.01, meta={"sources": ["synthetic"]})


def test_statistics_are_finite_and_named() -> None:
    stats = summary_statistics([_driver(1.5, 3, 30.0)])
    assert stats.shape == (len(STATISTICS),) and np.isfinite(stats).all()
    assert len(FEATURES) == len(STATISTICS) + 1 + len(NAMES)


def test_samples_come_from_prefixes_with_one_target() -> None:
    episode = _driver(1.5, 4, 60.0)  # a first part of 42 s: prefixes of 10 s and 30 s
    samples = driver_samples("T1.5", [episode], IDM)
    assert [round(s.seconds) for s in samples] == [10, 30, 42]
    # the target is calibrated once, on all of the data, and shared
    for s in samples[1:]:
        np.testing.assert_array_equal(s.target, samples[0].target)
    # the features are the prefix's own, its length among them
    prefix = first_seconds([episode.split(0.7)[0]], 10.0)
    assert data_seconds(prefix) == pytest.approx(10.0)
    np.testing.assert_array_equal(samples[0].features, driver_features(prefix, IDM))
    log_seconds = [s.features[FEATURES.index("log_seconds")] for s in samples]
    assert log_seconds == sorted(log_seconds) and log_seconds[0] == pytest.approx(np.log(10.0))
    # a prefix as long as the data is not a sample of its own
    short = driver_samples("T1.5", [_driver(1.5, 4, 12.0)], IDM)
    assert [round(s.seconds, 1) for s in short] == [8.4]


def test_samples_in_batches_are_each_drivers_own_and_an_unusable_one_costs_only_itself() -> None:
    drivers = [(f"T{T}", [_driver(T, 30 + i, 30.0)]) for i, T in enumerate(HEADWAYS[:4])]
    # four samples short enough that its first part has no 3 samples: unusable
    unusable = _driver(1.5, 40, 30.0).slice(0, 4)
    given = [*drivers[:2], ("bad", [unusable]), *drivers[2:]]
    done: list[int] = []
    found = batched_samples(given, IDM, batch=2, progress=done.append)
    assert done == [0, 2, 4, 5]
    assert isinstance(found[2], ValueError)
    for (driver, episodes), got in zip(given, found, strict=True):
        if driver == "bad":
            continue
        alone = driver_samples(driver, episodes, IDM)  # each search as it is alone
        assert not isinstance(got, Exception) and len(got) == len(alone)
        for a, b in zip(got, alone, strict=True):
            assert (a.driver, a.seconds) == (b.driver, b.seconds)
            np.testing.assert_array_equal(a.features, b.features)
            np.testing.assert_array_equal(a.target, b.target)


def test_the_guard_drops_the_weight_outside_the_training_span(model: PopulationModel) -> None:
    inside = model.feature_mean
    assert model.coverage(inside) == 1.0
    assert model.prior(inside, 60.0).strength == pytest.approx(model.strength)
    far = inside.copy()
    k = FEATURES.index("speed_std")
    far[k] = model.feature_hi[k] + 2 * GUARD_SD * model.feature_scale[k]
    assert model.coverage(far) == 0.0 and model.prior(far, 60.0).strength == 0.0
    halfway = inside.copy()
    halfway[k] = model.feature_lo[k] - 0.5 * GUARD_SD * model.feature_scale[k]
    assert model.coverage(halfway) == pytest.approx(0.5)
    # more data than the longest sample is not outside: it counts as the longest
    longer = inside.copy()
    longer[FEATURES.index("log_seconds")] = model.feature_hi[FEATURES.index("log_seconds")] + 5
    assert model.coverage(longer) == 1.0
    # outside the span the fit is exactly the textbook prior's: nothing of the population left
    cfg = GBIRLConfig.model_validate(
        {"reward": {"intent_prior": as_intent_prior(model.prior(far, 60.0)).model_dump()}}
    )
    combined = intent_prior(cfg, [])
    assert combined is not None and combined.strength == 0.3
    np.testing.assert_array_equal(combined.centre, TEXTBOOK_PRIOR.centre)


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
    np.testing.assert_array_equal(again.feature_lo, model.feature_lo)
    np.testing.assert_array_equal(again.feature_hi, model.feature_hi)
    assert again.coverage(features) == model.coverage(features)
    assert again.meta == {"sources": ["synthetic"]} and again.idm == model.idm


def test_a_version_1_artifact_is_refused_clearly(model: PopulationModel) -> None:
    old = model.to_dict()
    for key in ("feature_lo", "feature_hi", "guard_sd"):
        old.pop(key)
    old.update(version=1, features=[f for f in FEATURES if f != "log_seconds"])
    with pytest.raises(PopulationError, match="version 1 .* train the population model again"):
        PopulationModel.from_dict(old)


@pytest.mark.parametrize(
    "change",
    [
        {"version": 99},
        {"feature_lo": [1.0] * len(FEATURES), "feature_hi": [0.0] * len(FEATURES)},
        {"feature_hi": [0.0]},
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
    samples = [
        s
        for seed in range(MIN_DRIVERS + 1)
        for s in driver_samples("one", [_driver(1.5, seed, 20.0)], IDM)
    ]
    with pytest.raises(PopulationError, match=f"at least {MIN_DRIVERS} drivers"):
        fit_population(samples, IDM)


def test_the_prior_pulls_a_short_calibration_towards_its_centre(model: PopulationModel) -> None:
    short = [_driver(2.0, 11, seconds=15.0)]
    prior = model.intent_prior(short, source="pop_test")
    assert isinstance(prior, IntentPrior) and prior.source == "pop_test"
    assert prior.combine == "add"
    strong = prior.model_copy(update={"strength": 10.0})
    cfg = GBIRLConfig.model_validate({"reward": {"intent_prior": strong.model_dump()}})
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


def test_at_strength_0_the_population_changes_nothing(model: PopulationModel) -> None:
    episode = [_driver(1.8, 12, seconds=20.0)]
    zero = model.intent_prior(episode).model_copy(update={"strength": 0.0})
    with_zero = GBIRLConfig.model_validate({"reward": {"intent_prior": zero.model_dump()}})
    assert fit_intents(episode, with_zero, [0.0, 0.3]) == fit_intents(
        episode, GBIRLConfig(), [0.0, 0.3]
    )


def test_precisions_add() -> None:
    population = IDMPrior(
        centre=np.log([20.0, 1.0, 2.5, 1.5, 2.0]), scale=np.full(5, 0.2), strength=0.05
    )
    textbook = IDMPrior(TEXTBOOK_PRIOR.centre, TEXTBOOK_PRIOR.scale, 0.3)
    both = textbook.combined(population)
    p = np.exp(np.random.default_rng(0).normal(np.log(10.0), 0.8, (50, 5)))
    separate = 0.3 * textbook.penalty(p) + 0.05 * population.penalty(p)
    joint = both.strength * both.penalty(p)
    # equal up to a constant, so the calibration's argmin is the same
    np.testing.assert_allclose(joint - joint[0], separate - separate[0], atol=1e-9)
    assert textbook.combined(IDMPrior(population.centre, population.scale, 0.0)) is textbook


def test_old_configs_keep_their_meaning(model: PopulationModel) -> None:
    """A config written before ``combine`` existed: its prior replaces the textbook one."""
    given = model.intent_prior([_driver(1.8, 12, seconds=20.0)]).model_dump()
    given.pop("combine")
    cfg = GBIRLConfig.model_validate({"reward": {"intent_prior": given}})
    assert cfg.reward.intent_prior is not None and cfg.reward.intent_prior.combine == "replace"
    own = intent_prior(cfg, [])
    assert own is not None and own.strength == given["strength"]


def test_the_width_by_length_is_each_lengths_own_spread() -> None:
    # synthetic samples whose own calibration (a feature) is noisy at 10 s and exact with
    # whole parts: the regression explains the long samples' targets far better
    rng = np.random.default_rng(0)
    samples = []
    for d in range(40):
        target = rng.normal(0.0, 0.3, len(NAMES))
        for seconds, noise in ((10.0, 0.6), (30.0, 0.15), (120.0, 0.0)):
            features = np.zeros(len(FEATURES))
            features[FEATURES.index("log_seconds")] = np.log(seconds)
            features[-len(NAMES) :] = target + rng.normal(0.0, noise, len(NAMES))
            samples.append(
                DriverSample(driver=f"d{d}", features=features, target=target, seconds=seconds)
            )
    flat = fit_population(samples, IDM, ridge=1.0, strength=0.01)
    by_length = fit_population(samples, IDM, ridge=1.0, strength=0.01, width="length")
    assert flat.width == "global" and by_length.width == "length"
    np.testing.assert_allclose(by_length.width_log_seconds, np.log([10.0, 30.0, 120.0]))
    short, middle, long = (by_length.scale_at(np.log(s)) for s in (10.0, 30.0, 120.0))
    assert (short > middle).all() and (short > long).all()
    # the global spread lies between: too confident for 10 s, too shy for whole parts
    assert (short > flat.residual_scale).all() and (long < flat.residual_scale).all()
    # beyond the knots the nearest bin's spread; between them, interpolated in log seconds
    np.testing.assert_array_equal(by_length.scale_at(np.log(3.0)), short)
    between = by_length.scale_at(np.log(np.sqrt(10.0 * 30.0)))
    np.testing.assert_allclose(between, (short + middle) / 2)
    features = samples[0].features
    assert by_length.prior(features, 10.0).scale.tolist() == short.tolist()
    # the artifact keeps it; a global model's artifact has none and reads back as global
    again = PopulationModel.from_dict(json.loads(json.dumps(by_length.to_dict())))
    assert again.width == "length"
    np.testing.assert_array_equal(again.scale_at(np.log(17.0)), by_length.scale_at(np.log(17.0)))
    old = flat.to_dict()
    for key in ("width", "width_log_seconds", "width_by_length"):
        old.pop(key)
    assert PopulationModel.from_dict(old).width == "global"
    with pytest.raises(PopulationError, match="width must be one of"):
        fit_population(samples, IDM, width="wide")


@pytest.mark.parametrize(
    "change",
    [
        {"width_log_seconds": [2.0, 1.0], "width_by_length": [[0.1] * 5, [0.1] * 5]},
        {"width_log_seconds": [2.0], "width_by_length": [[0.0] * 5]},
        {"width_log_seconds": [2.0], "width_by_length": [[0.1] * 4]},
        {"width_log_seconds": [float("inf")], "width_by_length": [[0.1] * 5]},
    ],
)
def test_a_malformed_width_by_length_is_refused(model: PopulationModel, change: dict) -> None:
    with pytest.raises(PopulationError, match="width"):
        PopulationModel.from_dict({**model.to_dict(), **change})


def test_the_pooled_centre_replaces_the_textbook_only_where_its_check_chose_it(
    model: PopulationModel,
) -> None:
    drivers = [_driver(T, 20 + i, 40.0) for i, T in enumerate(HEADWAYS)]
    pooled = pooled_centre(drivers)
    # the population's own IDM, inside the search box, checked on the drivers' later data
    assert np.isfinite([pooled.textbook_score, pooled.pooled_score]).all()
    assert pooled.strength == GBIRLConfig().reward.intent_prior_strength
    assert ((np.exp(pooled.centre) >= LO - 1e-9) & (np.exp(pooled.centre) <= HI + 1e-9)).all()
    assert pooled.chosen == (pooled.pooled_score < pooled.textbook_score)
    chosen = dataclasses.replace(pooled, textbook_score=1.0, pooled_score=0.5)
    refused = dataclasses.replace(pooled, textbook_score=1.0, pooled_score=1.0)
    assert chosen.chosen and not refused.chosen
    features, episodes = model.feature_mean, [_driver(1.5, 30, 20.0)]
    with_pooled = dataclasses.replace(model, pooled=chosen)
    prior = with_pooled.intent_prior(episodes, source="pop_x")
    # in the textbook prior's place: its widths and strength, the pooled centre
    assert prior.combine == "replace" and prior.source == "pop_x"
    assert prior.strength == pytest.approx(chosen.strength)
    np.testing.assert_allclose(np.log([prior.centre[k] for k in NAMES]), chosen.centre)
    np.testing.assert_allclose([prior.scale[k] for k in NAMES], TEXTBOOK_PRIOR.scale)
    textbook = dataclasses.replace(TEXTBOOK_PRIOR, strength=0.3)
    assert with_pooled.intent_idm_prior(features, 20.0, textbook) == chosen.prior()
    # a check that did not choose it leaves the model exactly as without it
    without = dataclasses.replace(model, pooled=refused)
    assert without.intent_prior(episodes) == model.intent_prior(episodes)
    np.testing.assert_array_equal(
        without.intent_idm_prior(features, 20.0, textbook).centre,
        textbook.combined(model.prior(features, 20.0)).centre,
    )
    # the artifact keeps it, and refuses a malformed one
    again = PopulationModel.from_dict(json.loads(json.dumps(with_pooled.to_dict())))
    assert again.replaces_textbook and again.pooled is not None
    np.testing.assert_allclose(again.pooled.centre, chosen.centre)
    assert PopulationModel.from_dict(model.to_dict()).pooled is None
    bad = with_pooled.to_dict()
    bad["pooled"] = {**bad["pooled"], "centre": {**bad["pooled"]["centre"], "T": 1e6}}
    with pytest.raises(PopulationError, match="outside IDM's box"):
        PopulationModel.from_dict(bad)
    bad["pooled"] = {**bad["pooled"], "strength": float("nan")}
    with pytest.raises(PopulationError):
        PopulationModel.from_dict(bad)


def _row(seconds: float, up_to: float, centre: str, strength: float) -> LengthChoice:
    return LengthChoice(seconds, up_to, centre, strength, {"textbook@0.3": 0.2}, 5)


def test_the_check_chooses_the_prior_per_length_of_data(model: PopulationModel) -> None:
    # the population's centre chosen on whole parts, but a row for 10 s that all but pins the
    # intent to it and a row for 30 s that keeps the textbook's prior
    pooled = dataclasses.replace(
        pooled_centre([_driver(T, 20 + i, 40.0) for i, T in enumerate(HEADWAYS)]),
        textbook_score=1.0,
        pooled_score=0.5,
        by_length=(_row(10.0, 17.0, "pooled", 100.0), _row(30.0, 42.0, "textbook", 0.3)),
    )
    with_rows = dataclasses.replace(model, pooled=pooled)
    assert pooled.choice_at(8.0) == (True, 100.0) and pooled.choice_at(17.0) == (True, 100.0)
    assert pooled.choice_at(20.0) == (False, 0.3) and pooled.choice_at(60.0) == (True, 0.3)
    features, textbook = model.feature_mean, dataclasses.replace(TEXTBOOK_PRIOR, strength=0.3)
    # 10 s: the pooled centre at the row's strength, as GBIRL's config takes it
    short = with_rows.intent_prior_from(features, 10.0)
    assert short.combine == "replace" and short.strength == 100.0
    np.testing.assert_allclose(np.log([short.centre[k] for k in NAMES]), pooled.centre)
    assert with_rows.intent_idm_prior(features, 10.0, textbook).strength == 100.0
    # 30 s: the textbook's prior plus the ridge's, exactly as a model without the centre
    without = dataclasses.replace(model, pooled=None)
    assert with_rows.intent_prior_from(features, 30.0) == without.intent_prior_from(features, 30.0)
    np.testing.assert_array_equal(
        with_rows.intent_idm_prior(features, 30.0, textbook).centre,
        without.intent_idm_prior(features, 30.0, textbook).centre,
    )
    # a whole part: the whole-data choice
    assert with_rows.intent_prior_from(features, 60.0).strength == pytest.approx(0.3)
    assert with_rows.replaces_textbook and not with_rows.replaces_textbook_at(30.0)
    # the artifact keeps the rows; one without them chooses as on whole parts at every length
    again = PopulationModel.from_dict(json.loads(json.dumps(with_rows.to_dict())))
    assert again.pooled is not None and again.pooled.by_length == pooled.by_length
    bare = with_rows.to_dict()
    bare["pooled"] = {k: v for k, v in bare["pooled"].items() if k != "by_length"}
    old = PopulationModel.from_dict(bare)
    assert old.pooled is not None and old.pooled.choice_at(10.0) == (True, 0.3)


@pytest.mark.parametrize(
    "row",
    [
        {"centre": "mine"},
        {"strength": 1000.0},
        {"strength": -1.0},
        {"seconds": float("nan")},
        {"seconds": 50.0},  # beyond the lengths it serves
        {"scores": {"textbook@0.3": float("inf")}},
        {"scores": "fast"},
        {"episodes": "many"},
    ],
)
def test_a_malformed_lengths_choice_is_refused(model: PopulationModel, row: dict) -> None:
    pooled = dataclasses.replace(
        pooled_centre([_driver(T, 20 + i, 40.0) for i, T in enumerate(HEADWAYS)]),
        by_length=(_row(10.0, 17.0, "pooled", 10.0),),
    )
    data = dataclasses.replace(model, pooled=pooled).to_dict()
    data["pooled"]["by_length"] = [{**data["pooled"]["by_length"][0], **row}]
    with pytest.raises(PopulationError, match="length"):
        PopulationModel.from_dict(data)
    # out of order
    data["pooled"]["by_length"] = [
        _row(30.0, 42.0, "pooled", 1.0).to_dict(),
        _row(10.0, 17.0, "pooled", 1.0).to_dict(),
    ]
    with pytest.raises(PopulationError, match="in order"):
        PopulationModel.from_dict(data)


def test_the_check_scores_every_candidate_on_the_drivers_with_that_much_data() -> None:
    # first parts of 28 s: enough for a 10-s row; too short for a 30-s one, which is left to
    # the whole-data choice
    drivers = [_driver(T, 20 + i, 40.0) for i, T in enumerate(HEADWAYS)]
    pooled = pooled_centre(drivers, check_rows=((10.0, 17.0), (30.0, 42.0)))
    assert [(row.seconds, row.up_to_s) for row in pooled.by_length] == [(10.0, 17.0)]
    (row,) = pooled.by_length
    assert row.episodes == len(drivers)
    assert [(r.seconds, r.up_to_s) for r in pooled_centre(drivers).by_length] == list(CHECK_ROWS)
    strength = GBIRLConfig().reward.intent_prior_strength
    assert list(row.scores) == [f"textbook@{strength:g}"] + [
        f"pooled@{s:g}" for s in (strength, *CHECK_STRENGTHS)
    ]
    assert np.isfinite(list(row.scores.values())).all()
    # the row's choice is the best pooled strength where it beats the textbook, else textbook
    best = min(list(row.scores)[1:], key=row.scores.__getitem__)
    if row.scores[best] < row.scores[f"textbook@{strength:g}"]:
        assert f"{row.centre}@{row.strength:g}" == best
    else:
        assert (row.centre, row.strength) == ("textbook", strength)
    # no rows asked for: exactly the whole-data check of before
    plain = pooled_centre(drivers, check_rows=())
    assert plain.by_length == () and plain.pooled_score == pooled.pooled_score
    assert plain.textbook_score == pooled.textbook_score


def test_a_prior_strong_enough_to_pin_the_intent_is_accepted_and_bounded() -> None:
    good = {k: 1.0 for k in NAMES}
    assert IntentPrior(centre=good, scale=good, strength=100.0).strength == 100.0
    with pytest.raises(ValueError):
        IntentPrior(centre=good, scale=good, strength=100.5)
