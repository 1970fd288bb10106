"""The closed-loop loss's hand-written reverse pass against torch's autograd of
``torch_rollout`` (its reference) and against finite differences, on every branch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from service.irl.adhdp import DTYPE
from service.irl.basis import BasisSpec, Standardizer
from service.irl.episode import expert_arrays
from service.irl.gbirl.adjoint import RolloutSpacing, SpacingLoss, covers
from service.irl.gbirl.rollout import torch_rollout

INTENT = {"v0": 20.0, "T": 1.4, "s0": 2.0, "a": 1.2, "b": 1.8, "max_decel": 9.0}
SAFETY = {"min_gap": 2.0, "urgent_decel": 3.0}


def _windows(episode, n: int = 6, length: int = 80) -> dict[str, np.ndarray]:
    starts = np.linspace(0, len(episode) - length - 1, n).astype(int)
    pa = episode.prev_accel()
    return {
        "s0": episode.gap[starts],
        "v0": episode.speed[starts],
        "a0": pa[starts],
        "vl": np.stack([episode.leader_speed[a : a + length] for a in starts]),
        "obs": np.stack([episode.gap[a : a + length] for a in starts]),
    }


def _standardizer(episode, transform: str) -> tuple[BasisSpec, Standardizer]:
    X, _ = expert_arrays([episode])
    params = INTENT if transform == "car_idm_intent" else None
    std = Standardizer.fit(X, np.array([1.5]), transform, params)
    return BasisSpec(n_x=len(std.x_mean), state_degree=2), std


def _torch_loss_and_grad(tables, std, W, win, delay, safety) -> tuple[float, np.ndarray]:
    Wt = torch.as_tensor(W, dtype=DTYPE).requires_grad_(True)
    wt = {k: torch.as_tensor(v, dtype=DTYPE) for k, v in win.items()}
    sim = torch_rollout(tables, std, Wt, wt, 0.1, 3.0, 9.0, safety, delay)
    loss = ((sim - wt["obs"]) ** 2).sum() / float((win["obs"] ** 2).sum())
    (g,) = torch.autograd.grad(loss, Wt)
    return float(loss), g.numpy()


@pytest.mark.parametrize("transform", ["identity", "car_inv_gap", "car_idm_intent"])
@pytest.mark.parametrize("delay", [0, 4])
@pytest.mark.parametrize("safety", [None, SAFETY])
def test_loss_and_gradient_equal_autograds(episode, transform, delay, safety) -> None:
    spec, std = _standardizer(episode, transform)
    tables = spec.tables()
    assert covers(tables, std)
    win = _windows(episode)
    spacing = RolloutSpacing(
        tables, std, win, 0.1, 3.0, 9.0, safety, delay, float((win["obs"] ** 2).sum())
    )
    rng = np.random.default_rng(delay + len(transform))
    p = len(spec.terms)
    # Small random Ws keep the vertex inside the box and large ones clip it; a negative v^2
    # weight makes the parabolas concave (the minimum on a bound, no gradient through u).
    for size, curvature in ((0.05, 1.0), (0.5, 1.0), (5.0, 1.0), (0.5, -1.0)):
        W = rng.normal(0.0, size, p)
        W[-1] = curvature * (abs(W[-1]) + 0.5)  # the v^2 term
        loss, grad = spacing.loss_and_grad(W)
        ref_loss, ref_grad = _torch_loss_and_grad(tables, std, W, win, delay, safety)
        assert loss == pytest.approx(ref_loss, rel=1e-12)
        np.testing.assert_allclose(grad, ref_grad, rtol=1e-9, atol=1e-12 * np.abs(ref_grad).max())


def test_gradient_matches_finite_differences(episode) -> None:
    spec, std = _standardizer(episode, "car_idm_intent")
    win = _windows(episode, n=3, length=60)
    spacing = RolloutSpacing(
        spec.tables(), std, win, 0.1, 3.0, 9.0, SAFETY, 2, float((win["obs"] ** 2).sum())
    )
    rng = np.random.default_rng(7)
    W = rng.normal(0.0, 0.05, len(spec.terms))
    W[-1] = 1.0
    _, grad = spacing.loss_and_grad(W)
    eps = 1e-6
    for i in range(len(W)):
        d = np.zeros_like(W)
        d[i] = eps
        fd = (spacing.loss_and_grad(W + d)[0] - spacing.loss_and_grad(W - d)[0]) / (2 * eps)
        assert grad[i] == pytest.approx(fd, rel=1e-4, abs=1e-9), i


def test_the_autograd_function_hands_the_gradient_to_torch(episode) -> None:
    spec, std = _standardizer(episode, "car_idm_intent")
    win = _windows(episode, n=2, length=40)
    spacing = RolloutSpacing(
        spec.tables(), std, win, 0.1, 3.0, 9.0, None, 0, float((win["obs"] ** 2).sum())
    )
    W = torch.zeros(len(spec.terms), dtype=DTYPE)
    W[-1] = 1.0
    W.requires_grad_(True)
    loss = 3.0 * SpacingLoss.apply(W, spacing)
    (g,) = torch.autograd.grad(loss, W)
    expected = spacing.loss_and_grad(W.detach().numpy())
    assert float(loss) == pytest.approx(3.0 * expected[0])
    np.testing.assert_allclose(g.numpy(), 3.0 * expected[1])


def test_several_controls_are_left_to_autograd() -> None:
    spec = BasisSpec(n_x=2, n_u=2, state_degree=1)
    assert not covers(spec.tables(), Standardizer.identity(2, 2))
