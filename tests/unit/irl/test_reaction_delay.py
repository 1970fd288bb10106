"""Reaction delay: the delay line, the closed loops that use it, and GBIRL choosing it."""

from __future__ import annotations

import numpy as np
import pytest

from service.bench.synthetic import PERSONAS, idm_record, stop_and_go
from service.irl import Controller, Episode, closed_loop, fit, simulate
from service.irl.artifact import DelayedController
from service.irl.episode import ObservationDelay
from service.irl.idm import idm_accel

from .test_intent import SMALL


def test_delay_line_returns_what_was_seen_steps_before():
    line = ObservationDelay(2)
    out = [line.delayed((float(k),))[0] for k in range(5)]
    assert [float(x) for x in out] == [0.0, 0.0, 0.0, 1.0, 2.0]  # the first until 2 are seen
    line.reset()
    assert float(line.delayed((7.0,))[0]) == 7.0
    assert ObservationDelay(0).delayed((3.0,)) == (3.0,)  # no delay passes through
    with pytest.raises(ValueError, match="negative"):
        ObservationDelay(-1)


def test_simulate_feeds_the_policy_the_delayed_state():
    seen: list[float] = []

    def policy(s, v, vl, ap):
        seen.append(float(s[0]))
        return np.full_like(v, -0.5)

    leader = np.full(30, 5.0)
    sim = simulate(policy, leader, v0=5.0, s0=10.0, dt=0.1, delay=3)
    gaps = sim["gap"][0]
    assert seen[:4] == [gaps[0]] * 4
    np.testing.assert_allclose(seen[3:], gaps[: len(gaps) - 3])
    # delay 0 is the memoryless loop
    seen.clear()
    gaps = simulate(policy, leader, v0=5.0, s0=10.0, dt=0.1)["gap"][0]
    np.testing.assert_allclose(seen, gaps)


def _idm_controller(delay_s: float) -> Controller:
    par = PERSONAS["normal"]
    return Controller(
        algorithm="idm",
        kind="idm",
        parameters={k: {"value": v, "unit": ""} for k, v in par.items()},
        meta={"reaction_delay_s": delay_s} if delay_s else {},
    )


def test_a_delayed_controller_drives_the_same_in_every_closed_loop():
    leader = stop_and_go(60.0, 0.1, 3, v_max=12.0)
    ctrl = Controller.from_bytes(_idm_controller(0.5).to_bytes())  # survives the artifact
    assert ctrl.reaction_delay_s == 0.5
    rec = idm_record(PERSONAS["normal"], leader, 0.1, 3, reaction_delay_s=0.5)
    sim = closed_loop(ctrl, leader, v0=rec["speed"][0], s0=rec["gap"][0], dt=0.1)
    np.testing.assert_allclose(sim["gap"], rec["gap"], atol=1e-9)
    # the stepwise driver (what SUMO sessions and runs call) acts the same, step by step
    driver = ctrl.driven(0.1)
    assert isinstance(driver, DelayedController) and driver.reaction_delay_s == 0.0
    prev = np.r_[0.0, sim["accel"][:-1]]
    acts = [
        driver.act(g, v, vl, a)
        for g, v, vl, a in zip(sim["gap"], sim["speed"], leader, prev, strict=True)
    ]
    moving = sim["speed"][1:] > 0  # at a stop the realised acceleration is floored
    np.testing.assert_allclose(
        np.clip(acts, -9, 3)[:-1][moving], sim["accel"][:-1][moving], atol=1e-9
    )
    # the memoryless controller drives differently (the delay matters in stop-and-go)
    plain = closed_loop(_idm_controller(0.0), leader, v0=rec["speed"][0], s0=rec["gap"][0], dt=0.1)
    assert np.abs(plain["gap"] - sim["gap"]).max() > 0.1
    plain_ctrl = _idm_controller(0.0)
    assert plain_ctrl.driven(0.1) is plain_ctrl  # no delay: no wrapper
    with pytest.raises(ValueError, match="reaction_delay_s"):
        _idm_controller(9.0)


def test_idm_intent_accel_is_what_the_delayed_controller_uses():
    ctrl = _idm_controller(0.3)
    x = np.array([12.0, 8.0, 8.5, 0.0])
    assert ctrl.act(*x) == pytest.approx(float(idm_accel(*x[:3], PERSONAS["normal"])))


def _delayed_driver_episode(delay_s: float) -> Episode:
    leader = stop_and_go(120.0, 0.1, 4, v_max=12.0)
    cols = idm_record(PERSONAS["aggressive"], leader, 0.1, 4, reaction_delay_s=delay_s)
    return Episode.from_columns(cols, name=f"delay-{delay_s}", driver="delayed")


@pytest.mark.slow
def test_gbirl_finds_a_drivers_reaction_time_and_keeps_none_without_one():
    cal, val = _delayed_driver_episode(0.6).split()
    res = fit("gbirl", [cal], SMALL)
    table = res.history["reaction_delay"]
    assert [row["reaction_delay_s"] for row in table] == [0.0, 0.2, 0.4, 0.6]
    assert res.metrics["reaction_delay_s"] == pytest.approx(0.6)
    assert res.controller.reaction_delay_s == pytest.approx(0.6)
    assert res.controller.parameters["reaction_delay"] == {"value": 0.6, "unit": "s", "fixed": True}
    back = Controller.from_bytes(res.controller.to_bytes())
    sim = closed_loop(back, val.leader_speed, v0=val.speed[0], s0=val.gap[0], dt=val.dt)
    err = float(np.sqrt(((sim["gap"] - val.gap) ** 2).sum() / (val.gap**2).sum()))
    assert err < 0.05  # reproduces a delayed driver it has never seen this part of

    undelayed, _ = _delayed_driver_episode(0.0).split()
    res0 = fit("gbirl", [undelayed], SMALL)
    assert res0.metrics["reaction_delay_s"] == 0.0
    assert "reaction_delay_s" not in res0.controller.meta
    with pytest.raises(ValueError, match="reaction_delays_s"):
        fit("gbirl", [undelayed], {**SMALL, "reaction_delays_s": [0.0, 3.0]})
