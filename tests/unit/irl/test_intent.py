"""GBIRL with an IDM-shaped intended acceleration: the policy class contains the baseline."""

import numpy as np
import pytest
import torch

from service.irl import Controller, Episode, closed_loop, fit, spacing_rmspe
from service.irl.basis import Standardizer, state_transform
from service.irl.config import GBIRLConfig
from service.irl.gbirl import prefer_simplest
from service.irl.idm import idm_accel, idm_intent, idm_spacing_errors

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


@pytest.mark.slow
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


SMALL = {"intent": "idm", "n_patterns": 600, "restarts": 3, "refine": 1, "outer_steps": 2}


def _far_states(n: int = 50) -> np.ndarray:
    """States where the collision filter does not act (gap 20-40 m, opening)."""
    rng = np.random.default_rng(5)
    v = rng.uniform(2, 12, n)
    return np.stack([rng.uniform(20, 40, n), v, v + rng.uniform(0, 2, n), np.zeros(n)], 1)


@pytest.fixture(scope="module")
def unshrunk(episode):
    cal, _ = episode.split()
    return fit("gbirl", [cal], {**SMALL, "shrinkage": "none"})


@pytest.mark.slow
def test_blend_runs_from_the_intent_to_the_policy(unshrunk):
    from service.irl.gbirl import blended

    ctrl = unshrunk.controller
    assert "blend" not in ctrl.meta and "policy_weight" not in unshrunk.metrics
    x = _far_states()
    act = lambda c: c.act_batch(x[:, 0], x[:, 1], x[:, 2], x[:, 3])  # noqa: E731
    intent = ctrl.meta["reward"]["intent"]
    a_idm = np.clip(idm_accel(x[:, 0], x[:, 1], x[:, 2], intent, 9.0), -9.0, 3.0)
    np.testing.assert_allclose(act(blended(ctrl, 0.0)), a_idm, atol=1e-9)
    np.testing.assert_allclose(act(blended(ctrl, 1.0)), act(ctrl))
    half = blended(ctrl, 0.5)
    np.testing.assert_allclose(act(half), np.clip(0.5 * act(ctrl) + 0.5 * a_idm, -9, 3))
    back = Controller.from_bytes(half.to_bytes())
    assert back.meta["blend"]["policy_weight"] == 0.5
    np.testing.assert_allclose(act(back), act(half))
    with pytest.raises(ValueError, match="policy_weight"):
        blended(ctrl, 1.5)


def test_the_simplest_candidate_wins_unless_clearly_beaten():
    assert prefer_simplest([1.0, 0.97, 0.99], 0.02) == 1  # 3 % better: taken
    assert prefer_simplest([1.0, 0.99, 0.985], 0.02) == 0  # 1.5 % better: noise
    assert prefer_simplest([1.0, 0.5, 0.5], 0.0) == 1  # ties go to the simpler


@pytest.mark.slow
def test_holdout_shrinkage_keeps_the_best_held_out_weight(episode, unshrunk):
    cal, _ = episode.split()
    res = fit("gbirl", [cal], SMALL)  # shrinkage="holdout" is the default
    table = res.history["shrinkage"]
    assert [row["policy_weight"] for row in table] == [0.0, 0.25, 0.5, 0.75, 1.0]
    scores = [row["holdout_spacing_rmspe"] for row in table]
    best = table[prefer_simplest(scores, GBIRLConfig().selection.selection_margin)]
    assert res.metrics["policy_weight"] == best["policy_weight"]
    assert res.controller.meta["blend"]["policy_weight"] == best["policy_weight"]
    # the fit on all of the calibration data is the unshrunk one (same seed, same data)
    np.testing.assert_allclose(res.controller.arrays["W"], unshrunk.controller.arrays["W"])
    assert res.metrics["unshrunk_calibration_spacing_rmspe"] == pytest.approx(
        unshrunk.metrics["calibration_spacing_rmspe"]
    )
    with pytest.raises(ValueError, match="shrinkage_weights"):
        fit("gbirl", [cal], {**SMALL, "shrinkage_weights": [0.0, 2.0]})


def test_one_closed_loop_for_every_delay_and_restart_scores_as_each_alone(episode):
    """The fused loop gives exactly (bit for bit) what one simulate() per run gives."""
    from service.irl.episode import delay_steps, restart_points, simulate
    from service.irl.idm import idm_spacing_errors_by_delay, population_policy

    rng = np.random.default_rng(3)
    pops = [np.array([[14.0, 1.2, 2.5, 1.2, 1.8]]) * rng.uniform(0.7, 1.3, (6, 5)) for _ in "ab"]
    delays = [0.0, 0.4]
    fused = idm_spacing_errors_by_delay(pops, delays, [episode], 3.0, 9.0, 2, 20.0)
    for p, d, got in zip(pops, delays, fused, strict=True):
        err = np.zeros(len(p))
        starts = restart_points(len(episode), episode.dt, 2, 20.0)
        assert len(starts) == 3
        for q in starts:
            sim = simulate(
                population_policy(p, 9.0),
                episode.leader_speed[q:],
                v0=np.full(len(p), episode.speed[q]),
                s0=episode.gap[q],
                dt=episode.dt,
                max_accel=3.0,
                max_decel=9.0,
                delay=delay_steps(d, episode.dt),
            )["gap"]
            obs = episode.gap[q:]
            err += np.sqrt(((sim - obs) ** 2).sum(1) / (obs**2).sum())
        np.testing.assert_array_equal(got, err / len(starts))


def test_searches_in_lockstep_find_what_each_finds_alone(episode):
    from service.irl.baselines.idm import calibrate_by_delay, fit_idm
    from service.irl.config import IDMConfig

    cfg = IDMConfig(iterations=4, population=24, elite=4, prior_strength=0.3)
    together = calibrate_by_delay([episode], cfg, [0.0, 0.3])
    for delay, (par, err, hist) in zip([0.0, 0.3], together, strict=True):
        alone = fit_idm([episode], cfg.model_copy(update={"reaction_delay_s": delay}))
        assert par == alone.history["theta"][0]
        assert err == alone.metrics["calibration_spacing_rmspe"]
        assert hist == alone.history["loss"]


@pytest.mark.parametrize("cells", [1 << 23, 2000])  # one loop for all; a loop per few runs
def test_runs_of_many_datasets_share_a_loop_and_score_as_each_alone(episode, cells, monkeypatch):
    """A RunPlan scores population i on dataset i, every run of every dataset in one loop
    (prefixes of one episode, other episodes, restarts, delays), bit for bit as each alone."""
    import service.irl.idm
    from service.irl.idm import RunPlan, idm_spacing_errors_by_delay

    from .conftest import make_episode

    monkeypatch.setattr(service.irl.idm, "MAX_LOOP_CELLS", cells)

    other = make_episode("aggressive", 40.0, seed=5)
    half, short = episode.slice(0, len(episode) // 2), episode.slice(0, 150)
    unrelated = make_episode("normal", 80.0, seed=9)
    coarse = Episode.from_columns(  # every other sample: a step of 0.2 s in the same loop
        {k: getattr(unrelated, k)[::2] for k in ("t", "speed", "gap", "leader_speed")}
    )
    assert coarse.dt == pytest.approx(0.2)
    datasets = [[episode], [half], [short, other], [other.slice(0, 200)], [unrelated], [coarse]]
    delays = [0.0, 0.4, 0.0, 0.2, 0.0, 0.4]
    rng = np.random.default_rng(4)
    pops = [np.array([[14.0, 1.2, 2.5, 1.2, 1.8]]) * rng.uniform(0.7, 1.3, (5, 5)) for _ in delays]
    plan = RunPlan(datasets, delays, 2, 20.0)
    together = plan.errors(pops, 3.0, 9.0)
    for p, d, data, got in zip(pops, delays, datasets, together, strict=True):
        (alone,) = idm_spacing_errors_by_delay([p], [d], data, 3.0, 9.0, 2, 20.0)
        np.testing.assert_array_equal(got, alone)
    with pytest.raises(ValueError, match="one delay per dataset"):
        RunPlan(datasets, delays[:2])
    with pytest.raises(ValueError, match="one population per dataset"):
        plan.errors(pops[:2], 3.0, 9.0)
