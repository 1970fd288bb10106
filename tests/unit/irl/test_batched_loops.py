"""The wider closed loops (several runs, several candidates, several refined paths as lanes of
one loop) give each lane exactly the numbers it gets alone, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from service.irl.basis import BasisSpec, Standardizer
from service.irl.config import GBIRLConfig
from service.irl.episode import RunStart, expert_arrays, simulate, simulate_runs
from service.irl.gbirl import fit as gbirl_fit
from service.irl.gbirl.problem import prepare
from service.irl.gbirl.scoring import calibration_score, qpolicy_batch
from service.irl.types import Throttle

from .conftest import make_episode, window_spacing

INTENT = {"v0": 20.0, "T": 1.4, "s0": 2.0, "a": 1.2, "b": 1.8, "max_decel": 9.0}
SAFETY = {"min_gap": 2.0, "urgent_decel": 3.0}


def _policy(episode, population: int, seed: int = 0):
    X, _ = expert_arrays([episode])
    std = Standardizer.fit(X, np.array([1.5]), "car_idm_intent", INTENT)
    tables = BasisSpec(n_x=4, state_degree=2).tables()
    rng = np.random.default_rng(seed)
    Ws = rng.normal(0.0, 0.3, (population, len(tables.ex_x)))
    Ws[:, -1] = np.abs(Ws[:, -1]) + 0.5  # mostly convex in u, some lanes clipped
    return tables, std, Ws


def _score_one_run_at_a_time(tables, std, Ws, episodes, cfg, delay):
    """The scoring as it was: one closed loop per run, runs in order."""
    pol = qpolicy_batch(tables, std, Ws, cfg.max_accel, cfg.max_decel, SAFETY)
    tot, runs = np.zeros(len(Ws)), 0
    with np.errstate(all="ignore"):
        for ep in episodes:
            starts = {0, int(0.7 * len(ep))}
            pa = ep.prev_accel()
            for q in sorted(starts):
                sim = simulate(
                    pol,
                    ep.leader_speed[q:],
                    v0=np.full(len(Ws), ep.speed[q]),
                    s0=ep.gap[q],
                    dt=ep.dt,
                    a0=pa[q],
                    max_accel=cfg.max_accel,
                    max_decel=cfg.max_decel,
                    delay=delay,
                )["gap"]
                obs = ep.gap[q:]
                err = np.sqrt(((sim - obs) ** 2).sum(1) / (obs**2).sum())
                tot += np.where(np.isfinite(err), err, 1e3)
                runs += 1
    return tot / runs


@pytest.mark.parametrize("delay", [0, 3])
@pytest.mark.parametrize("population", [1, 3, 6])
def test_runs_as_lanes_of_one_loop_equal_one_loop_per_run(delay, population) -> None:
    episode = make_episode(seconds=40.0, seed=5)
    tables, std, Ws = _policy(episode, population)
    pa = episode.prev_accel()
    starts = [0, 120, 300]
    runs = [
        RunStart(episode.leader_speed[q:], episode.gap[q], episode.speed[q], pa[q]) for q in starts
    ]

    def policy(copies):
        lanes = np.tile(Ws, (copies, 1))
        return qpolicy_batch(tables, std, lanes, 3.0, 9.0, SAFETY)

    together = simulate_runs(policy(len(runs)), runs, len(Ws), dt=0.1, delay=delay)
    for q, gaps in zip(starts, together, strict=True):
        alone = simulate(
            policy(1),
            episode.leader_speed[q:],
            v0=np.full(len(Ws), episode.speed[q]),
            s0=episode.gap[q],
            a0=pa[q],
            dt=0.1,
            delay=delay,
        )["gap"]
        assert gaps.shape == alone.shape == (len(Ws), len(episode) - q)
        assert np.array_equal(gaps, alone)


@pytest.mark.parametrize("delay", [0, 3])
def test_the_calibration_score_of_one_wide_loop_equals_one_loop_per_run(delay) -> None:
    episodes = [make_episode(seconds=40.0, seed=5), make_episode("aggressive", 30.0, seed=6)]
    tables, std, Ws = _policy(episodes[0], 4, seed=1)
    cfg = GBIRLConfig.model_validate({"seed": 0})
    wide = calibration_score(tables, std, Ws, episodes, cfg, SAFETY, delay)
    alone = _score_one_run_at_a_time(tables, std, Ws, episodes, cfg, delay)
    assert np.array_equal(wide, alone)


def test_groups_scored_together_equal_each_group_scored_alone() -> None:
    """The refinement scores the iterates of all its paths in one call, each path as alone
    (Q's coefficients are summed term by term, so no lane depends on the lanes around it)."""
    episodes = [make_episode(seconds=60.0, seed=7)]
    tables, std, Ws = _policy(episodes[0], 16, seed=2)
    cfg = GBIRLConfig.model_validate({"seed": 0})
    sizes = [11, 1, 4]
    together = calibration_score(tables, std, Ws, episodes, cfg, SAFETY, 3)
    cuts = np.cumsum(sizes)[:-1]
    alone = np.concatenate(
        [calibration_score(tables, std, W, episodes, cfg, SAFETY, 3) for W in np.split(Ws, cuts)]
    )
    assert np.array_equal(together, alone)


@pytest.mark.parametrize("delay", [0, 4])
@pytest.mark.parametrize("safety", [None, SAFETY])
def test_losses_and_gradients_of_several_w_equal_each_alone(episode, delay, safety) -> None:
    X, _ = expert_arrays([episode])
    std = Standardizer.fit(X, np.array([1.5]), "car_idm_intent", INTENT)
    tables = BasisSpec(n_x=4, state_degree=2).tables()
    spacing = window_spacing(episode, tables, std, safety, delay)
    _, _, Ws = _policy(episode, 3, seed=delay)
    alone = [spacing.loss_and_grad(W) for W in Ws]
    together = spacing.loss_and_grad_many(list(Ws))
    for (la, ga), (lt, gt) in zip(alone, together, strict=True):
        assert la == lt
        assert np.array_equal(ga, gt)
    spacing.precompute(list(Ws))
    assert spacing.loss_and_grad(Ws[2])[0] == alone[2][0]
    assert len(spacing._ready) == 2  # each result is handed out once


def test_paths_stepping_together_equal_each_path_descended_alone(episode) -> None:
    cfg = GBIRLConfig.model_validate({"seed": 0, "restarts": 3, "refine": 2, "outer_steps": 3})
    problem = prepare([episode], cfg, Throttle(None), None, 0.0, None)
    assert problem.spacing is not None
    candidates, _ = gbirl_fit.screen(problem, Throttle(None))
    together: dict[str, list] = {"loss": [], "theta": [], "W": []}
    paths = gbirl_fit._descend_together(problem, candidates[:2], together, lambda loss: None)
    alone: dict[str, list] = {"loss": [], "theta": [], "W": []}
    singles = [
        gbirl_fit._descend_together(problem, [c], alone, lambda loss: None)[0]
        for c in candidates[:2]
    ]
    assert together == alone
    assert [len(p) for p in paths] == [4, 4]
    for path, single in zip(paths, singles, strict=True):
        for (r1, w1), (r2, w2) in zip(path, single, strict=True):
            assert torch.equal(r1, r2) and torch.equal(w1, w2)
