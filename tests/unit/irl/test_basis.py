import json

import numpy as np
import pytest
import torch

from service.irl.artifact import Controller
from service.irl.basis import (
    BasisSpec,
    argmin_u,
    features,
    grad_u,
    q_coefficients,
    state_monomials,
)

IDM_TEXTBOOK = {"v0": 30.0, "T": 1.5, "s0": 2.0, "a": 1.0, "b": 1.5}


def test_spec_round_trip_and_size():
    spec = BasisSpec(n_x=2, state_degree=4, u_linear_degree=1, u_linear_min_degree=1)
    assert spec.size == 17  # thesis Table 4
    again = BasisSpec.from_dict(json.loads(json.dumps(spec.to_dict())))
    assert again == spec and again.terms == spec.terms
    bad = spec.to_dict()
    bad["terms"] = bad["terms"][:-1]
    with pytest.raises(ValueError):
        BasisSpec.from_dict(bad)
    with pytest.raises(ValueError):
        BasisSpec.from_dict({**spec.to_dict(), "nonsense": 1})


def test_features_numpy_torch_agree_and_match_definition():
    spec = BasisSpec(n_x=3, n_u=2, state_degree=3, u_linear_degree=2, u_quadratic_degree=1)
    t = spec.tables()
    rng = np.random.default_rng(1)
    z, v = rng.normal(size=(7, 3)), rng.normal(size=(7, 2))
    ex = np.array([a for a, _ in spec.terms])
    eu = np.array([b for _, b in spec.terms])
    ref = np.prod(z[:, None] ** ex, -1) * np.prod(v[:, None] ** eu, -1)
    np.testing.assert_allclose(features(t, z, v), ref, atol=1e-12)
    np.testing.assert_allclose(
        features(t, torch.tensor(z), torch.tensor(v)).numpy(), ref, atol=1e-12
    )


def test_grad_u_matches_finite_differences():
    spec = BasisSpec(n_x=2, n_u=2, state_degree=2, u_linear_degree=2, u_quadratic_degree=1)
    t = spec.tables()
    rng = np.random.default_rng(2)
    z, v = rng.normal(size=(5, 2)), rng.normal(size=(5, 2))
    g = grad_u(t, z, v)
    eps = 1e-6
    for j in range(2):
        dv = np.zeros(2)
        dv[j] = eps
        fd = (features(t, z, v + dv) - features(t, z, v - dv)) / (2 * eps)
        np.testing.assert_allclose(g[..., j], fd, atol=1e-7)


def _brute(spec, W, z, lo, hi, n=161):
    grid = np.stack(np.meshgrid(*[np.linspace(lo[i], hi[i], n) for i in range(2)]), -1).reshape(
        -1, 2
    )
    q = features(spec.tables(), np.repeat(z[None], len(grid), 0), grid) @ W
    return grid[np.argmin(q)]


def test_joint_argmin_two_coupled_controls_and_box():
    spec = BasisSpec(n_x=2, n_u=2, state_degree=2, u_linear_degree=1)
    t = spec.tables()
    names = spec.term_names()
    rng = np.random.default_rng(3)
    W = rng.normal(size=spec.size) * 0.3
    # Convex, strongly coupled quadratic in (u0, u1).
    W[names.index("u0^2")], W[names.index("u1^2")], W[names.index("u0*u1")] = 1.0, 1.0, 1.6
    z = rng.normal(size=(6, 2))
    lo, hi = np.array([-5.0, -5.0]), np.array([5.0, 5.0])
    u = argmin_u(t, W, z, lo, hi)
    g = (features(t, z, u)[:, None, :] * 0).sum()  # shape check only
    assert u.shape == (6, 2) and g == 0
    # unconstrained: gradient of Q in u vanishes (joint solve, not per-control)
    dq = np.einsum("npj,p->nj", grad_u(t, z, u), W)
    np.testing.assert_allclose(dq, 0.0, atol=1e-9)
    # tight box: the projected solve matches brute force, the clip may not
    lo, hi = np.array([-0.2, -0.1]), np.array([0.2, 0.1])
    for k in range(len(z)):
        up = argmin_u(t, W, z[k : k + 1], lo, hi, box="projected")[0]
        ub = _brute(spec, W, z[k], lo, hi)
        assert np.all(up >= lo - 1e-12) and np.all(up <= hi + 1e-12)
        qp = features(t, z[k : k + 1], up[None]) @ W
        qb = features(t, z[k : k + 1], ub[None]) @ W
        assert qp[0] <= qb[0] + 1e-5
        uc = argmin_u(t, W, z[k : k + 1], lo, hi, box="clip")[0]
        assert np.all(uc >= lo) and np.all(uc <= hi)


def test_single_control_clip_is_exact():
    spec = BasisSpec(n_x=1, state_degree=2)
    t = spec.tables()
    W = np.array([0.0, 0.0, 3.0, 1.0])  # terms: x, x^2, u, x*u ... plus u^2
    W = np.zeros(spec.size)
    names = spec.term_names()
    W[names.index("u0")], W[names.index("u0^2")] = 4.0, 1.0  # argmin = -2
    u = argmin_u(t, W, np.zeros((1, 1)), np.array([-1.0]), np.array([1.0]))
    assert u[0, 0] == -1.0
    u = argmin_u(t, W, np.zeros((1, 1)), np.array([-3.0]), np.array([1.0]))
    assert u[0, 0] == pytest.approx(-2.0)


def test_an_action_is_the_same_alone_and_in_any_batch():
    """Q's coefficients are summed term by term (selected_sums), so a lane's action does not
    depend on the lanes beside it (a BLAS product's row sums do: blocks of four rows, the rows
    left over and a lone row are each summed in their own order)."""
    tables = BasisSpec(n_x=4, state_degree=2).tables()
    rng = np.random.default_rng(3)
    z = rng.normal(size=(41, 4)) * 10 ** rng.uniform(-3, 3, (41, 4))
    W = rng.normal(size=(41, len(tables.ex_x))) * 10 ** rng.uniform(-3, 3, (41, len(tables.ex_x)))
    whole = argmin_u(tables, W, z, [-3.0], [2.0])
    for size in (1, 2, 3, 4, 5, 7, 17):
        for start in range(0, 41 - size, 5):
            part = slice(start, start + size)
            np.testing.assert_array_equal(
                argmin_u(tables, W[part], z[part], [-3.0], [2.0]), whole[part]
            )
    g, H = q_coefficients(tables, W, z)
    mw = state_monomials(tables, z) * W
    np.testing.assert_allclose(g, mw @ tables.sel_g, rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(H[:, :, 0], mw @ tables.sel_h[:, 0, :], rtol=1e-12, atol=1e-300)


def test_only_a_qpolicy_controller_has_q_policy_parts():
    idm = Controller("idm", "idm", {k: {"value": v} for k, v in IDM_TEXTBOOK.items()})
    with pytest.raises(ValueError, match="no Q-policy"):
        idm.qpolicy_parts()
