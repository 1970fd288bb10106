"""The intent-family experiment: its loop is the intent's, and each family fits its own data."""

import dataclasses

import numpy as np
import pytest

from experiments.intent_family import (
    MEAN,
    TARGETS,
    calibrate_family,
    family_errors,
    parameter_names,
    safe_speed,
)
from service.bench.synthetic import stop_and_go
from service.irl import Episode
from service.irl.baselines.idm import calibrate_each
from service.irl.config import GBIRLConfig
from service.irl.episode import leader_step_speeds
from service.irl.gbirl.problem import intent_idm_config
from service.irl.idm import HI, LO, NAMES, idm_spacing_errors


def test_the_familys_loop_with_idm_is_the_intents_loop(episode):
    cfg = intent_idm_config(GBIRLConfig())
    p = LO + (HI - LO) * np.random.default_rng(0).random((64, len(NAMES)))
    mine = family_errors("idm", p, [episode], cfg)
    theirs = idm_spacing_errors(
        p, [episode], cfg.max_accel, cfg.max_decel, cfg.restarts, cfg.restart_min_s,
        leader_motion="ballistic",
    )  # fmt: skip
    np.testing.assert_allclose(mine, theirs, rtol=1e-12)


@pytest.mark.parametrize("leader_braking", [None, 2.5, 9.0])
def test_the_safe_speed_stops_in_time(leader_braking):
    # reacting T late at v, then braking at b, the follower stops s0 behind a leader that
    # brakes at bl (b if the model has none) from vl: v T + v^2 / 2b = s - s0 + vl^2 / 2bl
    par = {"T": np.array([1.2]), "b": np.array([2.5]), "s0": np.array([2.0])}
    if leader_braking is not None:
        par["bl"] = np.array([leader_braking])
    s, vl = np.array([30.0]), np.array([10.0])
    v = safe_speed(s, vl, par)
    stop = v * par["T"] + v**2 / (2 * par["b"])
    np.testing.assert_allclose(stop, s - par["s0"] + vl**2 / (2 * par.get("bl", par["b"])))


def drive(family: str, par: dict[str, float], seconds: float = 60.0) -> Episode:
    """A recording of ``family`` with ``par`` behind the bench's stop-and-go leader, stepped
    as the experiment's loop steps (so its own parameters score zero)."""
    cfg = intent_idm_config(GBIRLConfig())
    dt = 0.1
    vl = stop_and_go(seconds, dt, 3)
    lead = leader_step_speeds(vl, "ballistic")
    p = {k: np.array([v]) for k, v in par.items()}
    s, v = np.array([2.0 + 1.5 * vl[0]]), np.array([float(vl[0])])
    gap, speed = [], []
    for k in range(len(vl)):
        gap.append(float(s[0]))
        speed.append(float(v[0]))
        acc = (TARGETS[family](s, v, np.array([vl[k]]), p, dt) - v) / dt
        acc = np.minimum(np.fmax(acc, -cfg.max_decel), cfg.max_accel)
        vn = np.maximum(0.0, v + acc * dt)
        s = s + (lead[k] - 0.5 * (v + vn)) * dt
        v = vn
    t = np.arange(len(vl)) * dt
    return Episode.from_columns({"t": t, "gap": gap, "speed": speed, "leader_speed": vl})


@pytest.mark.parametrize("family", ["krauss", "gipps", "krauss_bl", "gipps_bl"])
def test_each_family_fits_its_own_driver_better_than_idm_does(family):
    truth = {"v0": 25.0, "T": 1.3, "s0": 2.5, "a": 1.5, "b": 3.0}
    if family.endswith("_bl"):
        truth["bl"] = 8.0
    ep = drive(family, truth)
    cfg = intent_idm_config(GBIRLConfig())
    row = np.array([[truth[k] for k in parameter_names(family)]])
    assert family_errors(family, row, [ep], cfg)[0] < 1e-9
    quick = cfg.model_copy(update={"iterations": 10, "prior_strength": 0.0})
    _, fit_error = calibrate_family(family, [ep], quick)
    ((_, idm_error, _),) = calibrate_each([[ep]], quick, [None])
    assert fit_error < 0.01
    assert fit_error < idm_error


def test_the_mean_of_idm_and_krauss_drives_between_them(episode):
    cfg = intent_idm_config(GBIRLConfig())
    idm = np.array([30.0, 1.5, 2.0, 1.0, 1.5])
    krauss = np.array([30.0, 1.2, 2.5, 2.0, 3.0])
    s, v, vl = np.array([20.0]), np.array([10.0]), np.array([8.0])
    par = {k: np.array([x]) for k, x in zip(parameter_names(MEAN), [*idm, *krauss], strict=True)}
    par["two_sqrt_ab"] = 2 * np.sqrt(par["a"] * par["b"])
    alone = [
        TARGETS["idm"](s, v, vl, par, 0.1),
        TARGETS["krauss"](s, v, vl, {k: par[f"k_{k}"] for k in NAMES}, 0.1),
    ]
    np.testing.assert_allclose(TARGETS[MEAN](s, v, vl, par, 0.1), np.mean(alone, axis=0))
    row = np.concatenate([idm, krauss])[None]
    assert np.isfinite(family_errors(MEAN, row, [episode], cfg)).all()


def test_the_switchs_ratios_read_only_the_calibration_part(episode, monkeypatch):
    import service.bench.realdata as realdata
    from experiments.intent_family import calibration_ratios
    from experiments.nested import CALIBRATION_FRACTION

    test_part = episode.split(CALIBRATION_FRACTION)[1]
    gap = np.array(episode.gap)
    gap[len(episode) - len(test_part) :] *= 3.0  # another test part: must change nothing
    rows = []
    for ep in (episode, dataclasses.replace(episode, gap=gap)):
        monkeypatch.setattr(realdata, "load_episodes", lambda path, ep=ep: [ep])
        rows.append(calibration_ratios("unused.csv", seconds=(20.0,)))
    (row,) = rows[0]
    assert rows[1] == rows[0]
    assert row["family"] in ("krauss", "gipps", "krauss_bl", "gipps_bl")
    assert np.isfinite(row["ratio_to_idm"]) and row["ratio_to_idm"] > 0
