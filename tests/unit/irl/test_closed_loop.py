"""The numpy closed loop: SUMO's ballistic update, or the reference protocol's held leader."""

import numpy as np
import pytest

from service.irl.episode import leader_step_speeds, simulate
from service.irl.idm import idm_accel

IDM = {"v0": 25.0, "T": 1.3, "s0": 2.0, "a": 1.2, "b": 1.8}


def _leader(n: int = 300, dt: float = 0.1) -> np.ndarray:
    t = np.arange(n) * dt
    return np.maximum(0.0, 10.0 + 6.0 * np.sin(2 * np.pi * t / 18.0))


def _idm(s, v, vl, ap):  # type: ignore[no-untyped-def]
    return idm_accel(s, v, vl, {k: np.array([x]) for k, x in IDM.items()}, 9.0)


def test_both_vehicles_move_ballistically() -> None:
    vl, dt = _leader(), 0.1
    out = simulate(_idm, vl, v0=10.0, s0=20.0, dt=dt)
    s, v = out["gap"][0], out["speed"][0]
    np.testing.assert_allclose(
        np.diff(s), ((vl[:-1] + vl[1:]) - (v[:-1] + v[1:])) / 2 * dt, atol=1e-12
    )


def test_held_leader_is_the_reference_scripts_loop() -> None:
    """tools/idm_reference.py's idm_sim, written out: the leader held at vl[k] over a step
    (the model itself is the library's one IDM)."""
    vl, dt = _leader(), 0.1
    v, s, ref = 10.0, 20.0, []
    p = IDM
    for k in range(len(vl)):
        ref.append(s)
        acc = float(idm_accel(s, v, vl[k], p, 9.0))
        vn = max(0.0, v + acc * dt)
        s = s + (vl[k] - 0.5 * (v + vn)) * dt
        v = vn
    out = simulate(_idm, vl, v0=10.0, s0=20.0, dt=dt, max_accel=4.0, leader_motion="held")
    np.testing.assert_allclose(out["gap"][0], ref, atol=1e-9)


def test_the_two_leader_motions_differ_by_half_a_step_of_leader_speed_change() -> None:
    """Whatever the follower does, gap_ballistic - gap_held telescopes to
    (vl[k] - vl[0]) dt / 2 for the same accelerations; the closed loops stay that close."""
    vl, dt = _leader(), 0.1
    ball = simulate(_idm, vl, v0=10.0, s0=20.0, dt=dt)["gap"][0]
    held = simulate(_idm, vl, v0=10.0, s0=20.0, dt=dt, leader_motion="held")["gap"][0]
    bound = 0.5 * dt * np.ptp(vl)
    assert 0.2 * bound < np.max(np.abs(ball - held)) < 2 * bound


def test_leader_step_speeds() -> None:
    vl = np.array([[0.0, 2.0, 4.0], [1.0, 1.0, 3.0]])
    np.testing.assert_allclose(leader_step_speeds(vl), [[1.0, 3.0, 4.0], [1.0, 2.0, 3.0]])
    np.testing.assert_allclose(leader_step_speeds(vl, "held"), vl)
    with pytest.raises(ValueError, match="leader motion"):
        leader_step_speeds(vl, "euler")  # type: ignore[arg-type]
