"""GBIRL with an IDM-shaped intended acceleration: the policy class contains the baseline."""

import numpy as np
import pytest
import torch

from service.irl import Controller, closed_loop, fit, spacing_rmspe
from service.irl.artifact import idm_accel
from service.irl.baselines.idm import idm_spacing_errors
from service.irl.basis import Standardizer, idm_intent, state_transform

INTENT = {"v0": 14.0, "T": 1.2, "s0": 2.5, "a": 1.2, "b": 1.8, "max_decel": 9.0}


def _states(n: int = 200) -> np.ndarray:
    rng = np.random.default_rng(3)
    s = rng.uniform(0.5, 40, n)
    v = rng.uniform(0, 15, n)
    return np.stack([s, v, np.maximum(v + rng.normal(0, 2, n), 0), rng.normal(0, 0.5, n)], 1)


def test_intent_is_idm_in_numpy_and_torch():
    x = _states()
    a_np = idm_intent(x[:, 0], x[:, 1], x[:, 2], INTENT)
    xt = torch.as_tensor(x)
    a_t = idm_intent(xt[:, 0], xt[:, 1], xt[:, 2], INTENT).numpy()
    ref = idm_accel(x[:, 0], x[:, 1], x[:, 2], INTENT, 9.0)
    np.testing.assert_allclose(a_np, ref, atol=1e-12)
    np.testing.assert_allclose(a_t, ref, atol=1e-12)
    f = state_transform("car_idm_intent", x, INTENT)
    assert f.shape == (len(x), 4)
    np.testing.assert_allclose(f[:, 0], ref, atol=1e-12)


def test_intent_transform_needs_its_parameters():
    with pytest.raises(ValueError, match="car_idm_intent needs"):
        state_transform("car_idm_intent", _states(), {"v0": 1.0})


def test_standardizer_round_trips_transform_parameters():
    std = Standardizer.fit(_states(), np.array([1.0]), "car_idm_intent", INTENT)
    back = Standardizer.from_dict(std.to_dict())
    assert back.transform_params == pytest.approx(INTENT)
    x = _states(10)
    np.testing.assert_allclose(back.z(x), std.z(x))
    plain = Standardizer.fit(_states(), np.array([1.0]), "car_inv_gap")
    assert "transform_params" not in plain.to_dict()  # old artifacts stay byte-identical


def test_gbirl_with_intent_is_at_least_its_idm_on_calibration(episode):
    cal, val = episode.split()
    cfg = {"intent": "idm", "n_patterns": 600, "restarts": 3, "refine": 1, "outer_steps": 2}
    res = fit("gbirl", [cal], cfg)
    meta = res.controller.meta
    intent = meta["reward"]["intent"]
    assert set(intent) == set(INTENT)
    assert res.controller.parameters["intent_T"]["fixed"] is True
    # The screening always contains the pure intent, so calibration can only improve on it
    # (up to the tiny weights that keep the other terms in the cost).
    p = np.array([[intent[k] for k in ("v0", "T", "s0", "a", "b")]])
    idm_cal = idm_spacing_errors(p, [cal], 3.0, 9.0)[0]
    assert res.metrics["calibration_spacing_rmspe"] <= idm_cal * 1.05 + 1e-3
    # The artifact carries the intent: reloaded, it acts the same.
    back = Controller.from_bytes(res.controller.to_bytes())
    x = _states(50)
    np.testing.assert_allclose(
        back.act_batch(x[:, 0], x[:, 1], x[:, 2], x[:, 3]),
        res.controller.act_batch(x[:, 0], x[:, 1], x[:, 2], x[:, 3]),
    )
    sim = closed_loop(back, val.leader_speed, v0=val.speed[0], s0=val.gap[0], dt=val.dt)
    assert spacing_rmspe(sim["gap"], val.gap) < 0.2


def test_idm_objective_restarts_only_long_enough_runs(episode):
    p = np.array([[14.0, 1.2, 2.5, 1.2, 1.8]])
    one = idm_spacing_errors(p, [episode], 3.0, 9.0)
    # 80 s episode: restarts at 1/3 and 2/3 leave 53 s and 27 s, both below 60 s -> same value
    np.testing.assert_allclose(idm_spacing_errors(p, [episode], 3.0, 9.0, 2, 60.0), one)
    with_restart = idm_spacing_errors(p, [episode], 3.0, 9.0, 2, 20.0)
    assert not np.allclose(with_restart, one)


def test_restart_points_leave_enough_time():
    from service.irl.episode import restart_points

    assert restart_points(3000, 0.1, 2, 60.0) == [0, 1000, 2000]  # 200 s and 100 s remain
    assert restart_points(900, 0.1, 2, 60.0) == [0, 300]  # 60 s and 30 s remain
    assert restart_points(900, 0.1, 2, 61.0) == [0]
    assert restart_points(100, 0.1, 0, 0.0) == [0]
