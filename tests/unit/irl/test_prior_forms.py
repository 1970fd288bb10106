"""The intent prior's two further forms: relative to the error, and weighed down by the data's
length. Both leave the classic (additive, fixed) calibration as it was."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from service.bench.synthetic import idm_record, stop_and_go
from service.irl import Episode
from service.irl.baselines.idm import calibrate_by_delay
from service.irl.config import GBIRLConfig, IDMConfig
from service.irl.gbirl.problem import intent_idm_config, intent_prior

# A driver far from the textbook IDM (b 1.5, a 1.0, T 1.5): the prior has something to pull.
BRAKER = {"v0": 30.0, "T": 1.0, "s0": 2.0, "a": 2.0, "b": 3.5}
FAST = {"iterations": 12, "population": 96, "elite": 12, "search_restarts": 1}


def _braker(seconds: float = 120.0) -> Episode:
    leader = stop_and_go(seconds, 0.1, 5, v_max=14.0)
    cols = idm_record(BRAKER, leader, 0.1, 5)
    return Episode.from_columns(cols, name="braker", driver="braker")


def _fit(episodes: list[Episode], **cfg: object) -> dict[str, float]:
    ((par, _, _),) = calibrate_by_delay(episodes, IDMConfig(seed=0, **FAST, **cfg), [0.0])  # type: ignore[arg-type]
    return par


def _distance(par: dict[str, float]) -> float:
    """Log distance from the driver's own parameters (v0 left out: below 14 m/s the data
    hardly show it)."""
    return float(np.sqrt(sum(np.log(par[k] / BRAKER[k]) ** 2 for k in ("T", "s0", "a", "b"))))


def test_a_relative_prior_pulls_a_closely_fitted_driver_less() -> None:
    ep = _braker()
    none = _fit([ep])
    additive = _fit([ep], prior_strength=0.3)
    # the same pull as the additive 0.3 where the error is 0.2 (0.3 / 0.2)
    relative = _fit([ep], prior_strength=1.5, prior_form="relative")
    assert _distance(none) < 0.35  # noise-free IDM data: the search comes near the driver
    # on data an IDM fits to well under 0.2, the relative prior weighs less than the additive
    assert _distance(relative) < _distance(additive)
    assert relative["b"] > additive["b"]  # the braker's b (3.5) against the textbook's 1.5


def test_per_second_weight_falls_with_the_data() -> None:
    ep = _braker(60.0)
    # twice the data at prior_per_s equal to one copy's length = half the strength on one copy
    twice = _fit([ep, ep], prior_strength=0.6, prior_per_s=60.0)
    half = _fit([ep], prior_strength=0.3)
    assert twice == half
    once = _fit([ep], prior_strength=0.6, prior_per_s=60.0)
    assert once == _fit([ep], prior_strength=0.6)  # at its own length: the fixed weight


def test_defaults_are_the_classic_forms() -> None:
    cfg = intent_idm_config(GBIRLConfig())
    assert cfg.prior_form == "additive" and cfg.prior_per_s is None
    chosen = intent_idm_config(
        GBIRLConfig.model_validate(
            {"reward": {"intent_prior_form": "relative", "intent_prior_per_s": 60}}
        )
    )
    assert chosen.prior_form == "relative" and chosen.prior_per_s == 60


@pytest.mark.parametrize(
    "reward",
    [{"intent_prior_form": "square"}, {"intent_prior_per_s": 0}, {"intent_prior_per_s": 1e5}],
)
def test_bad_forms_are_refused(reward: dict[str, object]) -> None:
    with pytest.raises(ValidationError):
        GBIRLConfig.model_validate({"reward": reward})


def test_per_second_weight_scales_the_textbook_part_of_a_combined_prior_only() -> None:
    ep = _braker(60.0)  # 600 samples of 0.1 s
    own = {"centre": dict(BRAKER), "scale": dict.fromkeys(BRAKER, 0.5), "strength": 0.2}
    reward = {"intent_prior": {**own, "combine": "add"}, "intent_prior_strength": 0.6}
    fixed = intent_prior(GBIRLConfig.model_validate({"reward": reward}), [ep])
    halved = intent_prior(
        GBIRLConfig.model_validate({"reward": {**reward, "intent_prior_per_s": 30.0}}), [ep]
    )
    expected = intent_prior(
        GBIRLConfig.model_validate({"reward": {**reward, "intent_prior_strength": 0.3}}), [ep]
    )
    assert fixed is not None and halved is not None and expected is not None
    np.testing.assert_allclose(halved.centre, expected.centre, rtol=1e-12)
    np.testing.assert_allclose(halved.scale, expected.scale, rtol=1e-12)
    assert not np.array_equal(halved.scale, fixed.scale)
