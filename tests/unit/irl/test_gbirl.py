import numpy as np
import pytest
import torch

from service.irl import closed_loop, fit, make_config, spacing_rmspe
from service.irl.adhdp import DTYPE, ValueIteration
from service.irl.basis import BasisSpec, Standardizer, argmin_u
from service.irl.dynamics import CarKinematics
from service.irl.gbirl import expert_arrays, implicit_grad, sample_patterns, torch_rollout
from service.irl.rewards import CarTrackingReward


def _problem(episode):
    X, U = expert_arrays([episode])
    rng = np.random.default_rng(0)
    xp, up = sample_patterns(
        X, U, 300, rng, noise=0.5, uniform_fraction=0.3, max_accel=3, max_decel=9
    )
    std = Standardizer(X.mean(0), X.std(0) + 0.5, np.array([1.0]))
    spec = BasisSpec(n_x=4, state_degree=2)
    tab = spec.tables()
    vi = ValueIteration(
        tab,
        std,
        xp,
        up,
        CarKinematics(dt=0.1).step(xp, up),
        u_lo=np.array([-9.0]),
        u_hi=np.array([3.0]),
        gamma=0.9,
    )
    reward = CarTrackingReward()
    xt, ut = torch.as_tensor(xp, dtype=DTYPE), torch.as_tensor(up, dtype=DTYPE)
    win = {
        "s0": torch.tensor([episode.gap[0], episode.gap[200]], dtype=DTYPE),
        "v0": torch.tensor([episode.speed[0], episode.speed[200]], dtype=DTYPE),
        "a0": torch.zeros(2, dtype=DTYPE),
        "vl": torch.as_tensor(np.stack([episode.leader_speed[:60], episode.leader_speed[200:260]])),
        "obs": torch.as_tensor(np.stack([episode.gap[:60], episode.gap[200:260]])),
    }
    xe, ue = torch.as_tensor(X, dtype=DTYPE), torch.as_tensor(U[:, 0], dtype=DTYPE)

    def cost(raw):
        return reward.cost(xt, ut, raw)

    def loss(W, raw):
        sim = torch_rollout(tab, std, W, win, 0.1, 3.0, 9.0)
        u = std.u(argmin_u(tab, W, std.z(xe), np.array([-9.0]), np.array([3.0])))[:, 0]
        return ((sim - win["obs"]) ** 2).sum() / (win["obs"] ** 2).sum() + 0.1 * (
            (u - ue) ** 2
        ).mean()

    return vi, reward, cost, loss


@pytest.mark.slow
def test_implicit_gradient_matches_finite_differences(episode):
    vi, reward, cost, loss = _problem(episode)
    raw = reward.raw_from_values({"w_gap": 0.3, "w_dv": 1.0, "w_jerk": 0.5})

    def total(r):
        W = vi.solve(cost(r), iterations=3000, tol=1e-13).W
        return float(loss(W, r))

    W = vi.solve(cost(raw), iterations=3000, tol=1e-13).W
    val, g = implicit_grad(vi, cost, raw, W, loss)
    assert val == pytest.approx(total(raw), rel=1e-9)
    eps = 1e-5
    for i in range(len(raw)):
        d = torch.zeros_like(raw)
        d[i] = eps
        fd = (total(raw + d) - total(raw - d)) / (2 * eps)
        assert g[i].item() == pytest.approx(fd, rel=2e-3, abs=1e-7), reward.params[i].name


@pytest.mark.slow
def test_gbirl_smoke_fits_and_tracks(episode):
    cal, val = episode.split(0.7)
    cfg = make_config("gbirl", {"n_patterns": 400, "restarts": 3, "refine": 1, "outer_steps": 3})
    events = []
    res = fit("gbirl", [cal], cfg, progress=events.append)
    assert events and events[-1].fraction == 1.0
    assert set(res.history) >= {"loss", "theta", "W"}
    assert set(res.controller.parameters) >= {"s0", "T", "v_free", "w_gap", "w_dv", "w_jerk"}
    assert all(v["value"] > 0 for v in res.controller.parameters.values())
    sim = closed_loop(res.controller, val.leader_speed, v0=val.speed[0], s0=val.gap[0], dt=val.dt)
    assert spacing_rmspe(sim["gap"], val.gap) < 0.3
    assert sim["gap"].min() > 0  # the safety filter prevents collisions
    assert np.all(sim["speed"] >= 0)


def test_configs_validate():
    with pytest.raises(ValueError):
        make_config("gbirl", {"no_such_key": 1})
    with pytest.raises(ValueError):
        make_config("gbirl", {"gamma": 1.5})
    with pytest.raises(ValueError):
        make_config("nope", {})
    for alg in ("gbirl", "idm", "idm_default", "bc"):
        assert make_config(alg, None).seed == 0


@pytest.mark.parametrize("delay", [0, 4])
def test_torch_rollout_drives_as_the_numpy_closed_loop(episode, delay):
    """The outer loop's differentiable rollout is the closed loop the controller is scored
    on, with and without a reaction delay."""
    from service.irl.episode import simulate
    from service.irl.gbirl import make_windows, qpolicy_batch

    vi, reward, cost, _ = _problem(episode)
    W = vi.solve(cost(reward.raw_from_values({"w_gap": 0.3, "w_dv": 1.0})), iterations=500).W
    X, _ = expert_arrays([episode])
    std = Standardizer(X.mean(0), X.std(0) + 0.5, np.array([1.0]))
    tab = BasisSpec(n_x=4, state_degree=2).tables()
    win = make_windows([episode], 120, 60, 4)
    sim = torch_rollout(
        tab,
        std,
        W,
        {k: torch.as_tensor(v, dtype=DTYPE) for k, v in win.items()},
        0.1,
        3.0,
        9.0,
        delay=delay,
    ).numpy()
    pol = qpolicy_batch(tab, std, W.numpy()[None], 3.0, 9.0)
    for b in range(len(win["s0"])):
        ref = simulate(
            pol,
            win["vl"][b],
            v0=win["v0"][b],
            s0=win["s0"][b],
            dt=0.1,
            a0=win["a0"][b],
            max_accel=3.0,
            max_decel=9.0,
            delay=delay,
        )["gap"][0]
        np.testing.assert_allclose(sim[b], ref, rtol=1e-9, atol=1e-9)
        if delay:  # and the delay is not a no-op here
            undelayed = simulate(
                pol, win["vl"][b], v0=win["v0"][b], s0=win["s0"][b], dt=0.1, a0=win["a0"][b]
            )["gap"][0]
            assert np.abs(undelayed - ref).max() > 1e-3
