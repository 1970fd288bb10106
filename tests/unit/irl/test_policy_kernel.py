"""GBIRL's compiled loops give every lane numpy's numbers, bit for bit: the Q-policy's closed
loop (loop_kernel.qpolicy_lanes: scoring's batched Q-policy, and a controller's act_batch
blended with an IDM) and the outer loss's forward and reverse passes (spacing_forward,
spacing_reverse: RolloutSpacing's loss and gradient), on each state transform, with and
without the collision filter, delayed and not, with convex, concave and broken (NaN) lanes."""

from __future__ import annotations

import numpy as np
import pytest

from service.irl.artifact import Controller
from service.irl.basis import BasisSpec, Standardizer
from service.irl.episode import RunStart, _lanes_loop, expert_arrays, leader_step_speeds
from service.irl.gbirl import adjoint, policy_loop
from service.irl.gbirl.scoring import blend_policy, qpolicy_batch

from .conftest import make_episode, window_spacing

INTENT = {"v0": 20.0, "T": 1.4, "s0": 2.0, "a": 1.2, "b": 1.8, "max_decel": 9.0}
SAFETY = {"min_gap": 2.0, "urgent_decel": 3.0}
IDM_NAMES = ("v0", "T", "s0", "a", "b")


@pytest.fixture(autouse=True)
def _compiled_at_any_length(monkeypatch):
    monkeypatch.setattr(policy_loop, "COMPILED_POLICY_STEPS", 0)


def _basis(transform: str, seed: int, population: int):
    episode = make_episode(seed=seed)
    X, _ = expert_arrays([episode])
    std = Standardizer.fit(X, np.array([1.5]), transform, INTENT)
    tables = BasisSpec(n_x=std.x_mean.shape[0], state_degree=2).tables()
    rng = np.random.default_rng(seed)
    Ws = rng.normal(0.0, 0.3, (population, len(tables.ex_x)))
    Ws[:, -1] = np.abs(Ws[:, -1]) + 0.5  # mostly convex in u, some lanes clipped
    Ws[1, -1] = -0.7  # a concave lane: a bound is the minimum
    Ws[2, np.flatnonzero(tables.sel_g[:, 0])[-1]] = np.nan  # broken: NaN actions, full braking
    return episode, tables, std, Ws


def _loop_args(episode, copies: int, population: int, delay: int):
    """``simulate_runs``'s loop arguments for ``copies`` runs of ``episode`` (from its start
    and later) with ``population`` lanes each."""
    starts = [0, len(episode) // 3, len(episode) // 2][:copies]
    runs = [
        RunStart(episode.leader_speed[q:], episode.gap[q], episode.speed[q], 0.1 * q % 0.7)
        for q in starts
    ]
    longest = max(len(r.leader_speed) for r in runs)

    def per_lane(rows):
        padded = [np.concatenate([x, np.full(longest - len(x), x[-1])]) for x in rows]
        return np.repeat(np.stack(padded, axis=1), population, axis=1)

    def start(key):
        return np.repeat(np.array([getattr(r, key) for r in runs], float), population)

    vl = [np.asarray(r.leader_speed, float) for r in runs]
    return (
        per_lane(vl),
        per_lane([leader_step_speeds(x) for x in vl]),
        (start("gap"), start("speed"), start("prev_accel")),
        episode.dt,
        3.0,
        9.0,
        delay,
    )


def _same(policy, args):
    with np.errstate(all="ignore"):
        expected = _lanes_loop(policy, *args)
        compiled = policy.closed_loop(*args)
    assert compiled is not None
    for want, got in zip(expected, compiled, strict=True):
        np.testing.assert_array_equal(got, want)
    return expected


@pytest.mark.parametrize("transform", ["car_idm_intent", "car_inv_gap", "identity"])
@pytest.mark.parametrize("safety", [None, SAFETY])
@pytest.mark.parametrize("delay", [0, 3])
def test_scoring_policy_compiled_equals_numpy(transform, safety, delay):
    episode, tables, std, Ws = _basis(transform, 1, 6)
    copies = 3
    lanes = np.tile(Ws, (copies, 1))
    policy = qpolicy_batch(tables, std, lanes, 3.0, 9.0, safety)
    gaps = _same(policy, _loop_args(episode, copies, len(Ws), delay))[0]
    assert np.isfinite(gaps).all() and gaps.std() > 0  # the lanes really drove


@pytest.mark.parametrize("delay", [0, 1, 4])
@pytest.mark.parametrize("safety", [None, SAFETY])
def test_blended_controller_compiled_equals_numpy(delay, safety):
    episode, tables, std, Ws = _basis("car_idm_intent", 2, 3)
    meta = {
        "basis": BasisSpec(n_x=4, state_degree=2).to_dict(),
        "standardization": std.to_dict(),
        "reward": {"intent": INTENT},
        "policy_box": {"min_accel": -4.0, "max_accel": 2.0},
        "free_road": {"s0": 2.5, "T": 1.2, "v_free": 25.0},
    }
    if safety:
        meta["safety"] = safety
    controller = Controller(
        "gbirl", "qpolicy", {}, {"W": Ws[0]}, meta, {"max_accel": 2.5, "max_decel": 8.0}
    )
    weights = np.array([0.0, 0.35, 1.0])
    policy = blend_policy(controller, weights)(2)
    _same(policy, _loop_args(episode, 2, len(weights), delay))


def test_a_controller_that_blends_itself_stays_in_numpy():
    episode, tables, std, Ws = _basis("car_idm_intent", 3, 3)
    meta = {
        "basis": BasisSpec(n_x=4, state_degree=2).to_dict(),
        "standardization": std.to_dict(),
        "reward": {"intent": INTENT},
        "blend": {
            "policy_weight": 0.5,
            "intent": {k: INTENT[k] for k in ["v0", "T", "s0", "a", "b"]},
        },
    }
    controller = Controller("gbirl", "qpolicy", {}, {"W": Ws[0]}, meta)
    policy = blend_policy(controller, np.array([0.5]))(1)
    assert policy.closed_loop(*_loop_args(episode, 1, 1, 0)) is None


def test_short_loops_stay_in_numpy_until_the_compiled_loops_are_loaded(monkeypatch):
    monkeypatch.setattr(policy_loop, "COMPILED_POLICY_STEPS", 10**9)
    monkeypatch.setattr(policy_loop, "compiled_loops_loaded", lambda: False)
    episode, tables, std, Ws = _basis("car_idm_intent", 1, 3)
    policy = qpolicy_batch(tables, std, Ws, 3.0, 9.0)
    assert policy.closed_loop(*_loop_args(episode, 1, len(Ws), 0)) is None


@pytest.mark.parametrize("transform", ["car_idm_intent", "car_inv_gap", "identity"])
@pytest.mark.parametrize("safety", [None, SAFETY])
@pytest.mark.parametrize("delay", [0, 4])
def test_outer_loss_compiled_equals_numpy(monkeypatch, transform, safety, delay):
    import service.irl.loop_kernel  # noqa: F401 - loaded, as in any fit that used a large loop

    episode, tables, std, Ws = _basis(transform, 4, 4)  # convex, concave, NaN, convex
    Ws[0, -1] = 0.02  # a lane clipped at the box's bounds most of the time
    spacing = window_spacing(episode, tables, std, safety, delay)
    compiled = spacing._compiled(list(Ws))
    assert compiled is not None
    monkeypatch.setattr(adjoint, "compiled_loops_loaded", lambda: False)
    assert spacing._compiled(list(Ws)) is None
    numpy_passes = spacing.loss_and_grad_many(list(Ws))
    for (loss, grad), (want_loss, want_grad) in zip(compiled, numpy_passes, strict=True):
        assert loss == want_loss or (np.isnan(loss) and np.isnan(want_loss))
        np.testing.assert_array_equal(grad, want_grad)
    ordinary = numpy_passes[3][1]  # the passes really ran: a gradient, finite and not zero
    assert np.isfinite(ordinary).all() and np.abs(ordinary).max() > 0
