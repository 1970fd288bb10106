import numpy as np
import pytest

from service.irl import ALGORITHMS, closed_loop, fit, spacing_rmspe
from service.irl.baselines.idm import calibrate_by_delay, calibrate_by_prior
from service.irl.config import IDMConfig
from service.irl.idm import (
    HI,
    IDM_DEFAULT,
    LO,
    TEXTBOOK_PRIOR,
    IDMPrior,
    cross_entropy_searches,
    idm_spacing_errors,
)


@pytest.mark.parametrize(
    "alg,cfg",
    [
        ("idm", {"iterations": 5, "population": 48, "search_restarts": 1}),
        ("idm_default", {}),
        pytest.param("bc", {"epochs": 50}, marks=pytest.mark.slow),
        pytest.param(
            "gbirl",
            {"n_patterns": 200, "restarts": 2, "refine": 1, "outer_steps": 1},
            marks=pytest.mark.slow,
        ),
    ],
)
def test_smoke_same_interface(episode, alg, cfg):
    assert alg in ALGORITHMS
    cal, val = episode.split()
    res = fit(alg, [cal], cfg)
    assert res.controller.algorithm == alg
    sim = closed_loop(res.controller, val.leader_speed, v0=val.speed[0], s0=val.gap[0], dt=val.dt)
    assert set(sim) >= {"gap", "speed", "accel"}
    assert np.isfinite(spacing_rmspe(sim["gap"], val.gap))


@pytest.mark.slow
def test_idm_calibration_recovers_persona():
    from .conftest import make_episode

    # Data from the aggressive IDM persona (T = 0.8 s): calibration must beat the defaults.
    episode = make_episode("aggressive", 60.0)
    res = fit("idm", [episode], {"iterations": 15, "population": 96, "search_restarts": 1})
    p = np.array([[IDM_DEFAULT[k] for k in ("v0", "T", "s0", "a", "b")]])
    default_err = idm_spacing_errors(p, [episode], 3.0, 9.0)[0]
    assert res.metrics["calibration_spacing_rmspe"] < min(default_err / 3, 0.05)
    assert res.controller.parameters["T"]["value"] == pytest.approx(0.8, abs=0.3)


def test_searches_under_several_priors_in_lockstep_are_each_as_alone(episode):
    cal, _ = episode.split()
    cfg = IDMConfig(iterations=4, population=32, elite=6, search_restarts=1)
    off_centre = IDMPrior(TEXTBOOK_PRIOR.centre + 0.3, TEXTBOOK_PRIOR.scale, 10.0)
    priors = [None, TEXTBOOK_PRIOR, off_centre]
    together = calibrate_by_prior([cal], cfg.model_copy(update={"prior_strength": 0.0}), priors)
    for prior, (par, err, hist) in zip(priors, together, strict=True):
        ((alone, alone_err, alone_hist),) = calibrate_by_delay(
            [cal], cfg.model_copy(update={"prior_strength": 0.0}), [0.0], prior=prior
        )
        assert (par, err, hist) == (alone, alone_err, alone_hist)
    # the priors pull their searches apart
    assert together[0][0] != together[2][0]


def test_searches_on_several_datasets_in_lockstep_are_each_as_alone(episode):
    from service.irl.baselines.idm import calibrate_each

    cal, _ = episode.split()
    datasets = [[cal], [cal.slice(0, 120)], [episode]]
    cfg = IDMConfig(iterations=4, population=32, elite=6, search_restarts=1, prior_strength=0.5)
    off_centre = IDMPrior(TEXTBOOK_PRIOR.centre + 0.3, TEXTBOOK_PRIOR.scale, 10.0)
    for priors in (None, [None, off_centre, TEXTBOOK_PRIOR]):
        together = calibrate_each(datasets, cfg, priors)
        for i, data in enumerate(datasets):
            prior = None if priors is None else priors[i]
            alone_cfg = cfg if priors is None else cfg.model_copy(update={"prior_strength": 0.0})
            ((par, err, hist),) = calibrate_by_delay(data, alone_cfg, [0.0], prior=prior)
            assert together[i] == (par, err, hist)
    with pytest.raises(ValueError, match="one prior per dataset"):
        calibrate_each(datasets, cfg, [None])


def test_the_search_takes_another_models_box():
    """The cross-entropy search over a box of another size (another model's parameters) stays
    inside it and finds the minimum of a smooth error there; the IDM box is the default."""
    lo, hi = np.array([0.0, -1.0, 10.0]), np.array([1.0, 1.0, 20.0])
    best = np.array([0.25, -0.5, 19.0])
    seen: list[np.ndarray] = []

    def errors(ps: list[np.ndarray]) -> list[np.ndarray]:
        seen.append(ps[0])
        return [(((ps[0] - best) / (hi - lo)) ** 2).sum(1)]

    ((p, err),) = cross_entropy_searches(
        errors, [np.random.default_rng(0)], iterations=15, population=64, elite=8, box=(lo, hi)
    )
    assert all(ps.shape == (64, 3) and (ps >= lo).all() and (ps <= hi).all() for ps in seen)
    assert (np.abs(p - best) <= 0.05 * (hi - lo)).all(), p
    assert err < 1e-3
    ((q, _),) = cross_entropy_searches(
        lambda ps: [np.zeros(len(ps[0]))], [np.random.default_rng(0)],
        iterations=1, population=8, elite=2,
    )  # fmt: skip
    assert q.shape == (len(IDM_DEFAULT),) and (q >= LO).all() and (q <= HI).all()
