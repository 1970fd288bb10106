"""SUMO's Krauss as GBIRL's other intent family: the acceleration, its closed loop (numpy and
compiled), its calibration, the artifact, and GBIRL's switch on overwhelming evidence."""

from __future__ import annotations

import numpy as np
import pytest
from persona_client.runtime.krauss import KRAUSS_NAMES, krauss_accel

import service.irl.krauss as krauss
from service.bench.synthetic import stop_and_go
from service.irl import Controller, Episode
from service.irl.config import GBIRLConfig
from service.irl.episode import simulate, spacing_rmspe
from service.irl.gbirl import fit_gbirl
from service.irl.gbirl.problem import intent_idm_config

from .conftest import make_episode

# SUMO's krauss-calm persona of the bench (the bench's leader brakes at up to 10 m/s^2)
CALM = {"v0": 30.0, "T": 1.6, "s0": 2.5, "a": 1.2, "b": 2.5, "bl": 10.0}
FAST = {"n_patterns": 300, "restarts": 2, "refine": 1, "outer_steps": 2}


def krauss_episode(params: dict[str, float], seconds: float, seed: int) -> Episode:
    """A driver who drives exactly as Krauss does, behind the bench's stop-and-go leader."""
    dt = 0.1
    leader = stop_and_go(seconds, dt, seed)

    def policy(s: np.ndarray, v: np.ndarray, vl: np.ndarray, ap: np.ndarray) -> np.ndarray:
        return krauss_accel(s, v, vl, params, dt)

    out = simulate(policy, leader, v0=8.0, s0=20.0, dt=dt)
    t = np.arange(len(leader)) * dt
    return Episode.from_columns(
        {"t": t, "speed": out["speed"][0], "gap": out["gap"][0], "leader_speed": leader},
        name=f"krauss-{seed}",
        driver="krauss",
    )


def test_the_acceleration_is_sumos_ballistic_krauss_step() -> None:
    p, dt = dict(CALM), 0.1
    # free road: at most a, and v0 reached within one step
    assert krauss_accel(1e6, 10.0, 10.0, p, dt) == pytest.approx(p["a"])
    assert krauss_accel(1e6, 29.95, 30.0, p, dt) == pytest.approx(0.5)
    # behind a slow leader: the safe speed approached over tau
    s, v, vl = 20.0, 12.0, 5.0
    room = s - p["s0"] + vl * vl / (2 * max(p["b"], p["bl"]))
    hb = 0.5 * p["b"] * p["T"]
    v1 = -hb + np.sqrt(hb * hb + p["b"] * (2 * room - p["T"] * v))
    assert krauss_accel(s, v, vl, p, dt) == pytest.approx((v1 - v) / p["T"])
    # closer than half the reaction distance: brake to stop in the room
    assert krauss_accel(4.0, 10.0, 0.0, p, dt) == pytest.approx(-100.0 / (2 * 1.5))


def test_the_compiled_loop_is_numpys_bit_for_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    ep = make_episode(seconds=120.0, seed=3)
    cfg = intent_idm_config(GBIRLConfig())
    lo, hi = krauss.KRAUSS_BOX
    p = lo + (hi - lo) * np.random.default_rng(0).random((300, len(KRAUSS_NAMES)))
    compiled = krauss.krauss_spacing_errors(p, [ep], cfg)
    monkeypatch.setattr(krauss, "COMPILED_RUN_CELLS", 10**15)
    numpy_loop = krauss.krauss_spacing_errors(p, [ep], cfg)
    np.testing.assert_array_equal(compiled, numpy_loop)
    assert np.isfinite(compiled).all()


def test_the_controller_drives_as_it_was_scored_and_round_trips() -> None:
    ep = krauss_episode(CALM, 90.0, seed=1)
    cfg = intent_idm_config(GBIRLConfig()).model_copy(update={"restarts": 0})
    ctrl = krauss.krauss_controller(CALM, ep.dt, {"max_accel": cfg.max_accel, "max_decel": 9.0})
    assert ctrl.kind == "krauss" and set(ctrl.parameters) == set(KRAUSS_NAMES)
    again = Controller.from_bytes(ctrl.to_bytes())
    rng = np.random.default_rng(0)
    s, v, vl = rng.uniform(1, 60, 40), rng.uniform(0, 20, 40), rng.uniform(0, 20, 40)
    np.testing.assert_array_equal(ctrl.act_batch(s, v, vl), again.act_batch(s, v, vl))
    assert np.isfinite(again.act(None, 5.0, None))
    out = simulate(
        again.act_batch, ep.leader_speed, v0=ep.speed[0], s0=ep.gap[0], dt=ep.dt,
        max_accel=cfg.max_accel,
    )  # fmt: skip
    driven = spacing_rmspe(out["gap"][0], ep.gap)
    (scored,) = krauss.krauss_spacing_errors(
        krauss.parameter_row(CALM), [ep], cfg.model_copy(update={"max_decel": 9.0})
    )
    assert driven == pytest.approx(scored, rel=1e-9, abs=1e-12)
    assert driven < 1e-9  # the driver is this Krauss


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"meta": {}}, "krauss"),
        ({"meta": {"krauss": {"step_s": 0.0}}}, "step_s"),
        ({"meta": {"krauss": {"step_s": 2.0}}}, "step_s"),
        ({"parameters": {k: {"value": -1.0, "unit": ""} for k in KRAUSS_NAMES}}, "positive"),
    ],
)
def test_a_broken_krauss_artifact_is_refused(change: dict, message: str) -> None:
    good = krauss.krauss_controller(CALM, 0.1, {"max_accel": 3.0, "max_decel": 9.0})
    fields = {
        "algorithm": good.algorithm,
        "kind": good.kind,
        "parameters": good.parameters,
        "meta": good.meta,
        "limits": good.limits,
    }
    with pytest.raises((ValueError, KeyError), match=message):
        Controller(**{**fields, **change})


def test_the_search_finds_a_krauss_driver() -> None:
    ep = krauss_episode(CALM, 120.0, seed=2)
    params, err = krauss.calibrate_krauss([ep], intent_idm_config(GBIRLConfig()))
    assert err < 0.01
    assert set(params) == set(KRAUSS_NAMES)


@pytest.mark.slow
def test_gbirl_becomes_krauss_only_on_overwhelming_evidence() -> None:
    cfg = GBIRLConfig.model_validate(FAST)
    driver = krauss_episode(CALM, 300.0, seed=4)
    res = fit_gbirl([driver], cfg)
    assert res.controller.kind == "krauss", res.metrics
    assert res.metrics["intent_family_krauss"] == 1.0
    assert res.metrics["krauss_to_intent"] < cfg.reward.intent_family_switch_ratio
    replaced = res.controller.meta["intent_family"]["replaced"]
    assert replaced["kind"] == "qpolicy" and set(replaced["intent"]) >= {"v0", "T", "b"}

    idm_driver = make_episode(seconds=150.0, seed=4)
    res = fit_gbirl([idm_driver], cfg)
    assert res.controller.kind == "qpolicy"
    assert res.metrics["intent_family_krauss"] == 0.0
    assert res.metrics["krauss_to_intent"] >= cfg.reward.intent_family_switch_ratio

    off = cfg.model_copy(
        update={"reward": cfg.reward.model_copy(update={"intent_family_switch_ratio": 0.0})}
    )
    res = fit_gbirl([driver], off)
    assert res.controller.kind == "qpolicy" and "krauss_to_intent" not in res.metrics


@pytest.mark.slow
def test_short_data_are_no_evidence_for_krauss() -> None:
    cfg = GBIRLConfig.model_validate(FAST)
    short = krauss_episode(CALM, cfg.reward.intent_family_min_s - 10.0, seed=4)
    res = fit_gbirl([short], cfg)
    assert res.controller.kind == "qpolicy"
    assert "krauss_to_intent" not in res.metrics  # not even searched
