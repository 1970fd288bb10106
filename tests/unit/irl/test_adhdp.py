import numpy as np
import pytest
import scipy.linalg
import torch

from service.irl.adhdp import DTYPE, ValueIteration
from service.irl.basis import BasisSpec, Standardizer, argmin_u
from service.irl.dynamics import VanDerPol
from service.irl.rewards import RegulationCost


@pytest.mark.slow
def test_lqr_matches_discounted_riccati():
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    Q, R, gamma = np.diag([1.0, 0.5]), np.array([[0.2]]), 0.9
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, (400, 2))
    u = rng.uniform(-3, 3, (400, 1))
    xn = x @ A.T + u @ B.T
    spec = BasisSpec(n_x=2, state_degree=2, u_linear_degree=1, u_linear_min_degree=1)
    vi = ValueIteration(
        spec.tables(),
        Standardizer.identity(2, 1),
        x,
        u,
        xn,
        u_lo=np.array([-1e6]),
        u_hi=np.array([1e6]),
        gamma=gamma,
        ridge=0.0,
    )
    c = torch.as_tensor(
        0.5 * (np.einsum("ni,ij,nj->n", x, Q, x) + R[0, 0] * u[:, 0] ** 2), dtype=DTYPE
    )
    res = vi.solve(c, iterations=2000, tol=1e-12)
    assert res.converged
    # discounted LQR == undiscounted with sqrt(gamma) A, sqrt(gamma) B
    P = scipy.linalg.solve_discrete_are(np.sqrt(gamma) * A, np.sqrt(gamma) * B, Q / 2, R / 2)
    K = np.linalg.solve(R / 2 + gamma * B.T @ P @ B, gamma * B.T @ P @ A)
    xs = rng.uniform(-1, 1, (10, 2))
    u_vi = argmin_u(spec.tables(), res.W.numpy(), xs, np.array([-1e6]), np.array([1e6]))[:, 0]
    np.testing.assert_allclose(u_vi, -(xs @ K.T)[:, 0], atol=1e-8)


@pytest.mark.slow
def test_van_der_pol_converges_and_regulates():
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, (500, 2))
    u = rng.uniform(-10, 10, (500, 1))
    dyn = VanDerPol()
    spec = BasisSpec(n_x=2, state_degree=4, u_linear_degree=1, u_linear_min_degree=1)
    vi = ValueIteration(
        spec.tables(),
        Standardizer.identity(2, 1),
        x,
        u,
        dyn.step(x, u),
        u_lo=np.array([-10.0]),
        u_hi=np.array([10.0]),
        gamma=0.95,
    )
    cost = RegulationCost(2, r=100.0)
    raw = cost.raw_from_values({"q1": 5000.0, "q2": 2500.0})
    res = vi.solve(
        cost.cost(torch.as_tensor(x), torch.as_tensor(u), raw),
        iterations=200,
        tol=1e-4,
        relative_tol=True,
        keep_history=True,
    )
    assert res.converged and res.iterations < 200 and len(res.history) == res.iterations + 1
    xs = np.array([[1.0, 1.0]])
    for _ in range(1000):
        us = argmin_u(spec.tables(), res.W.numpy(), xs, np.array([-10.0]), np.array([10.0]))
        xs = dyn.step(xs, us)
    assert np.linalg.norm(xs) < 1e-2


def _autograd_jacobian(vi: ValueIteration, W: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    return torch.autograd.functional.jacobian(lambda w: vi.G(w, c), W)


def _van_der_pol_problem(
    seed: int, n: int, degree: int, bound: float, gamma: float, effort: float
) -> tuple[ValueIteration, torch.Tensor, np.random.Generator]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2, 2, (n, 2))
    u = rng.uniform(-4, 4, (n, 1))
    spec = BasisSpec(n_x=2, state_degree=degree, u_linear_degree=1, u_linear_min_degree=1)
    vi = ValueIteration(
        spec.tables(),
        Standardizer.identity(2, 1),
        x,
        u,
        VanDerPol().step(x, u),
        u_lo=np.array([-bound]),
        u_hi=np.array([bound]),
        gamma=gamma,
    )
    c = torch.as_tensor((x**2).sum(1) + effort * u[:, 0] ** 2, dtype=DTYPE)
    return vi, c, rng


def test_the_envelope_jacobian_equals_autograds_on_every_branch_of_the_policy():
    """dG/dW in closed form (one control: the envelope theorem) against autograd through the
    policy, at a converged W and at random ones, whose parabolas are concave for some
    patterns (minimum on a bound) and whose vertices are clipped for others."""
    vi, c, rng = _van_der_pol_problem(3, 300, 3, 2.0, 0.9, 0.5)
    converged = vi.solve(c, iterations=300, tol=1e-10).W
    branches = set()
    for W in [converged, *(torch.as_tensor(rng.normal(0, 1, vi.p), dtype=DTYPE) for _ in range(4))]:
        v = vi.policy_next(W).numpy()[:, 0]
        branches |= {"bound" if abs(abs(b) - 2.0) < 1e-12 else "inside" for b in v}
        np.testing.assert_allclose(
            vi.jacobian(W, c).numpy(), _autograd_jacobian(vi, W, c).numpy(), atol=1e-11, rtol=1e-9
        )
    assert branches == {"bound", "inside"}


def test_implicit_vjp_equals_the_autograd_formula():
    vi, c, rng = _van_der_pol_problem(4, 200, 2, 3.0, 0.8, 1.0)
    W = vi.solve(c, iterations=300, tol=1e-10).W
    grad_W = torch.as_tensor(rng.normal(0, 1, vi.p), dtype=DTYPE)
    A = torch.eye(vi.p, dtype=DTYPE) - _autograd_jacobian(vi, W, c)
    lam = torch.linalg.solve(A.T, grad_W)
    c_req = c.clone().requires_grad_(True)
    (expected,) = torch.autograd.grad(vi.G(W, c_req), c_req, grad_outputs=lam)
    np.testing.assert_allclose(
        vi.implicit_vjp(W, c, grad_W).numpy(), expected.numpy(), atol=1e-12, rtol=1e-9
    )


@pytest.mark.parametrize("u_quadratic_degree,u_linear_degree", [(0, 1), (1, 2), (0, 0)])
def test_one_controls_monomials_equal_the_basis_gather_bit_for_bit(
    u_quadratic_degree: int, u_linear_degree: int
) -> None:
    from service.irl.basis import control_monomials

    spec = BasisSpec(
        n_x=3, n_u=1, u_linear_degree=u_linear_degree, u_quadratic_degree=u_quadratic_degree
    )
    rng = np.random.default_rng(4)
    x = rng.normal(size=(40, 3))
    u = rng.normal(size=(40, 1))
    vi = ValueIteration(
        spec.tables(),
        Standardizer.identity(3, 1),
        x,
        u,
        x,
        u_lo=np.array([-2.0]),
        u_hi=np.array([2.0]),
    )
    assert vi._u_power is not None
    v = torch.as_tensor(
        np.concatenate([rng.normal(size=30) * 10.0 ** rng.integers(-8, 8, 30), [0.0, -0.0]]),
        dtype=DTYPE,
    )[:, None]
    ours, theirs = vi.control_monomials(v), control_monomials(vi.tables, v)
    assert ours.shape == theirs.shape
    assert torch.equal(ours, theirs)
    assert torch.equal(torch.signbit(ours), torch.signbit(theirs))
