"""SessionProcess: start/step/close, errors, and no SUMO process left behind -- also when the
parent dies abruptly. Personas and closed-loop replay run through it too."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from service.errors import NotFound, SimulationError
from service.sim.persona import record_persona
from service.sim.rollout import LinearFollower, closed_loop_leader_replay
from service.sim.vehicle import DEFAULT_LIMITS, clip_accel
from service.sim.worker import SessionProcess
from tests.support import wait_gone as wait_dead

pytestmark = pytest.mark.sumo


def test_start_step_close_leaves_no_process() -> None:
    sp = SessionProcess.start("highway_straight", seed=3, ego={"depart_speed": 20.0})
    pid = sp.pid
    assert pid and sp.alive and pid != os.getpid()
    obs = sp.step(acceleration=1.0)
    assert obs["speed"] == pytest.approx(20.1)
    obs = sp.step(acceleration=0.5, steps=10)
    assert obs["step"] == 11
    assert sp.observe()["t"] == obs["t"]
    rec = sp.recording()
    assert len(rec["speed"]) == 11
    assert sp.call("info_dict")["scenario"] == "highway_straight"
    with pytest.raises(SimulationError, match="unknown session method"):
        sp.call("_read")
    with pytest.raises(SimulationError, match="lane_change"):
        sp.step(lane_change=5)
    assert sp.alive  # errors in a call do not kill the worker
    sp.close()
    sp.close()  # idempotent
    assert not sp.alive
    assert wait_dead(pid, 2.0)
    with pytest.raises(SimulationError, match="closed"):
        sp.step()


def test_start_errors() -> None:
    with pytest.raises(NotFound):
        SessionProcess.start("no_such_scenario")
    with pytest.raises(SimulationError, match="SUMO worker failed"):
        SessionProcess.start("highway_straight", ego={"route": ["no_such_edge"]})


def test_killed_worker_is_reported() -> None:
    sp = SessionProcess.start("leader_replay")
    os.kill(sp.pid, signal.SIGKILL)
    with pytest.raises(SimulationError, match="died"):
        sp.step(acceleration=0.0)
    assert not sp.alive


def test_worker_exits_when_parent_dies_abruptly() -> None:
    code = textwrap.dedent(
        """
        import os, signal, sys
        from service.sim.worker import SessionProcess
        if __name__ == "__main__":
            sp = SessionProcess.start("ring_road")
            sp.step(acceleration=0.5)
            print(sp.pid, flush=True)
            os.kill(os.getpid(), signal.SIGKILL)  # no atexit, no finalizers
        """
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    child = int(proc.stdout.strip().splitlines()[-1])
    assert wait_dead(child, 10.0), "SUMO worker survived its parent"


def test_worker_ends_at_normal_parent_exit_without_close() -> None:
    code = textwrap.dedent(
        """
        from service.sim.worker import SessionProcess
        if __name__ == "__main__":
            sp = SessionProcess.start("leader_replay")
            print(sp.pid, flush=True)
            # no close(): the finalizer / atexit must end the worker
        """
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert wait_dead(int(proc.stdout.strip().splitlines()[-1]), 5.0)


def test_record_persona_params_change_gaps() -> None:
    close = record_persona(
        model="IDM",
        params={"tau": 0.8, "minGap": 1.5, "accel": 1.5, "decel": 2.0},
        duration=60.0,
    )
    far = record_persona(
        model="IDM",
        params={"tau": 2.0, "minGap": 4.0, "accel": 1.0, "decel": 1.5},
        duration=60.0,
    )
    assert len(close["t"]) == len(far["t"]) == 600
    g_close = np.array(close["gap"], dtype=float)
    g_far = np.array(far["gap"], dtype=float)
    assert g_far.mean() > g_close.mean() + 5.0
    assert not any(close["collision"]) and not any(far["collision"])
    # Same kinematic bookkeeping as a driven session.
    v, a = np.array(close["speed"]), np.array(close["accel"])
    assert np.max(np.abs(v[1:] - v[:-1] - a[:-1] * 0.1)) < 1e-6
    krauss = record_persona(model="Krauss", params={"tau": 1.5}, duration=10.0)
    assert len(krauss["speed"]) == 100


def test_closed_loop_leader_replay_matches_numpy_kinematics() -> None:
    dt, n = 0.1, 400
    t = np.arange(n) * dt
    leader = 12.0 + 4.0 * np.sin(2 * np.pi * t / 20.0)
    ctrl = LinearFollower(k_gap=0.4, k_rel=0.9, s0=2.0, T=1.2)
    out = closed_loop_leader_replay(ctrl, leader, v0=11.0, s0=18.0, dt=dt)
    assert set(out) >= {"speed", "gap", "accel"}
    assert out["speed"].shape == out["gap"].shape == out["accel"].shape == (n,)
    # The same controller integrated with numpy (exact ego kinematics, ballistic positions).
    v, s, prev = 11.0, 18.0, 0.0
    speeds, gaps = [], []
    for k in range(n):
        speeds.append(v)
        gaps.append(s)
        a = clip_accel(ctrl.act(s, v, leader[k], prev), v, dt, DEFAULT_LIMITS)
        vl_next = leader[min(k + 1, n - 1)]
        v_next = v + a * dt
        s += dt * ((leader[k] + vl_next) - (v + v_next)) / 2
        v, prev = v_next, a
    assert np.max(np.abs(out["speed"] - np.array(speeds))) < 1e-6
    assert np.max(np.abs(out["gap"] - np.array(gaps))) < 1e-6
    assert np.max(np.abs(out["leader_speed"] - leader)) < 1e-9
    assert not out["collision"].any()
    # The IRL library's numpy closed loop (calibration, numpy benchmarks) is the same loop:
    # the leader moves ballistically there too. Holding it over the step, as the reference
    # protocol's script does, is off by up to half a step of the leader's speed change.
    from service.irl.episode import simulate

    def policy(s, v, vl, ap):  # type: ignore[no-untyped-def]
        return np.array([ctrl.act(float(s[0]), float(v[0]), float(vl[0]), float(ap[0]))])

    limits = {"max_accel": DEFAULT_LIMITS.max_accel, "max_decel": DEFAULT_LIMITS.max_decel}
    numpy_gap = simulate(policy, leader, v0=11.0, s0=18.0, dt=dt, **limits)["gap"][0]
    assert np.max(np.abs(out["gap"] - numpy_gap)) < 1e-6
    held = simulate(policy, leader, v0=11.0, s0=18.0, dt=dt, leader_motion="held", **limits)
    assert np.max(np.abs(out["gap"] - held["gap"][0])) > 1e-2
    # A plain function works too (picklable: module-level).
    out2 = closed_loop_leader_replay(_const_accel, leader[:50], v0=10.0, s0=20.0, dt=dt)
    assert np.allclose(out2["accel"], 0.2)


def _const_accel(gap: float, speed: float, leader_speed: float, prev_accel: float) -> float:
    return 0.2


IDM = {"v0": 20.0, "T": 1.2, "s0": 2.0, "a": 1.5, "b": 2.0}


def _idm_artifact(**meta: float):  # type: ignore[no-untyped-def]
    from service.irl.artifact import Controller

    return Controller(
        algorithm="idm", kind="idm", parameters={k: {"value": v} for k, v in IDM.items()}, meta=meta
    )


def test_a_reaction_delay_is_applied_in_sumo_as_in_numpy() -> None:
    """A controller with a 0.5 s reaction time acts, in SUMO, on the state of 5 steps before."""
    from service.irl.episode import ObservationDelay

    dt, n = 0.1, 300
    t = np.arange(n) * dt
    leader = 12.0 + 4.0 * np.sin(2 * np.pi * t / 15.0)
    ctrl = _idm_artifact(reaction_delay_s=0.5)
    out = closed_loop_leader_replay(ctrl, leader, v0=12.0, s0=20.0, dt=dt)
    line, v, s, prev = ObservationDelay(5), 12.0, 20.0, 0.0
    gaps = []
    for k in range(n):
        gaps.append(s)
        a = clip_accel(ctrl.act(*line.delayed((s, v, leader[k], prev))), v, dt, DEFAULT_LIMITS)
        v_next = v + a * dt
        s += dt * ((leader[k] + leader[min(k + 1, n - 1)]) - (v + v_next)) / 2
        v, prev = v_next, a
    assert np.max(np.abs(out["gap"] - np.array(gaps))) < 1e-6
    plain = closed_loop_leader_replay(_idm_artifact(), leader, v0=12.0, s0=20.0, dt=dt)
    assert np.max(np.abs(plain["gap"] - out["gap"])) > 0.05  # the delay is not ignored
    # A session driven by it: a human takes over and gives back; the controller goes on.
    with SessionProcess.start("leader_replay", controller=ctrl.to_bytes()) as sp:
        sp.step(steps=30)
        sp.step(acceleration=-0.5, steps=5)
        obs = sp.step(steps=30)
        assert obs["interventions"] == 0 and not obs["collision"]


def test_session_with_controller_artifact_drives_itself() -> None:
    artifact = pytest.importorskip("service.irl.artifact")
    ctrl = artifact.Controller(
        algorithm="idm",
        kind="idm",
        parameters={
            k: {"value": v}
            for k, v in {"v0": 20.0, "T": 1.2, "s0": 2.0, "a": 1.5, "b": 2.0}.items()
        },
    )
    # None-valued ego options (as sent by wire models) mean "scenario default".
    with SessionProcess.start(
        "leader_replay", controller=ctrl.to_bytes(), ego={"depart_speed": None}
    ) as sp:
        obs = sp.step(steps=100)  # no command: the controller drives
        assert obs["interventions"] == 0 and obs["requested_accel"] is not None
        assert obs["gap"] > 2.0 and not obs["collision"]
        obs = sp.step(acceleration=1.0)  # a client command still wins
        assert obs["accel"] == pytest.approx(1.0)
