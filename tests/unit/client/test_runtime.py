"""The client's controller runtime (persona_client.runtime) without SUMO: it is the one
implementation the service uses, it needs only numpy, and drive() keeps each vehicle's state
between steps (a TraCI-like fake: tests/deploy/drive_probe.py)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from persona_client import sumo
from persona_client.runtime import artifact, basis, control, delay, idm, safety, vehicle

import service.irl.artifact
import service.irl.basis
import service.irl.episode
import service.irl.idm
import service.irl.standardize
import service.sim.control
import service.sim.vehicle
from tests.deploy.drive_probe import DRIVEN, FakeTraci
from tests.unit.sim.test_control_rules import idm_controller

ROOT = Path(__file__).resolve().parents[3]


def test_the_service_uses_the_runtime_not_a_copy() -> None:
    same = [
        (service.irl.artifact.Controller, artifact.Controller),
        (service.irl.artifact.DelayedController, artifact.DelayedController),
        (service.irl.basis.BasisSpec, basis.BasisSpec),
        (service.irl.basis.argmin_u, basis.argmin_u),
        (service.irl.standardize.Standardizer, basis.Standardizer),
        (service.irl.idm.idm_accel, idm.idm_accel),
        (service.irl.idm.idm_intent, idm.idm_intent),
        (service.irl.episode.ObservationDelay, delay.ObservationDelay),
        (service.irl.episode.safety_cap, safety.safety_cap),
        (service.sim.control.Pilot, control.Pilot),
        (service.sim.control.would_collide, control.would_collide),
        (service.sim.vehicle.clip_accel, vehicle.clip_accel),
        (service.sim.vehicle.VehicleLimits, vehicle.VehicleLimits),
    ]
    for served, runtime in same:
        assert served is runtime, served
    assert set(service.sim.control.__all__) == {*control.__all__, "load_controller"}


def _run_without(blocked: str, code: str) -> subprocess.CompletedProcess[str]:
    """``code`` in a fresh interpreter with only the client's folder on the path and the
    ``blocked`` package unimportable."""
    probe = f"import sys; sys.modules[{blocked!r}] = None\n{code}"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "clients")}
    return subprocess.run(
        [sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=60
    )


def test_importing_the_client_needs_no_numpy_and_drive_says_which_extra() -> None:
    # The driving rules and limits too: a session's worker without a controller loads no numpy.
    rules = "import persona_client.runtime.control, persona_client.runtime.vehicle"
    plain = _run_without("numpy", f"import persona_client\n{rules}\nprint('ok')")
    assert plain.returncode == 0 and plain.stdout.strip() == "ok", plain.stderr
    needing = _run_without("numpy", "import persona_client.sumo")
    assert needing.returncode != 0
    assert 'pip install "persona-client[sumo]"' in needing.stderr


def test_the_runtime_imports_nothing_of_the_service_or_torch() -> None:
    code = (
        "import json, sys, persona_client.sumo, persona_client.runtime.artifact as a\n"
        "c = a.Controller('idm', 'idm', {k: {'value': v} for k, v in "
        "dict(v0=30.0, T=1.5, s0=2.0, a=1.0, b=1.5).items()})\n"
        "c.act(20.0, 10.0, 11.0)\n"
        "loaded = {m.split('.')[0] for m, module in sys.modules.items() if module}\n"
        "print(json.dumps(sorted(loaded & "
        "{'service', 'torch', 'httpx', 'pydantic', 'gymnasium'})))"
    )
    done = _run_without("service", code)
    assert done.returncode == 0, done.stderr
    # persona_client itself brings httpx and pydantic (the web client); no server, no torch.
    assert set(json.loads(done.stdout)) <= {"httpx", "pydantic"}


def test_load_controller_reads_files_bytes_and_controllers_and_refuses_the_rest(
    tmp_path: Path,
) -> None:
    controller = idm_controller(reaction_delay_s=0.3)
    path = tmp_path / "ctl.npz"
    path.write_bytes(controller.to_bytes())
    for source in (path, str(path), controller.to_bytes(), controller):
        loaded = sumo.load_controller(source)
        assert loaded.to_bytes() == controller.to_bytes()
    assert sumo.load_controller(controller) is controller
    (tmp_path / "bad.npz").write_bytes(b"not a controller")
    with pytest.raises(ValueError, match="persona-controller"):
        sumo.load_controller(tmp_path / "bad.npz")
    with pytest.raises(TypeError, match="load_controller"):
        sumo.drive(FakeTraci(), DRIVEN, str(path))  # type: ignore[arg-type]


def test_drive_commands_each_vehicle_and_hands_back_the_ones_left_out() -> None:
    traci, controller = FakeTraci(), idm_controller()
    modes: dict[str, list[int]] = {vid: [] for vid in DRIVEN}
    traci.vehicle.setSpeedMode = lambda vid, mode: modes[vid].append(mode)  # type: ignore[method-assign]
    for k in range(20):
        steps = sumo.drive(traci, DRIVEN, controller)
        assert set(steps) == set(DRIVEN)
        for vid, step in steps.items():
            assert not step.intervened
            # The applied step is the controller's answer on this step's state, clipped.
            assert step.accel == pytest.approx(step.requested)
            assert traci.vehicle.commanded[vid] == pytest.approx(
                control.next_speed(traci.vehicle.speed[vid], step.accel, 0.1)
            )
        traci.vehicle.advance(k)
    assert modes == {vid: [control.SPEED_MODE_MANUAL] for vid in DRIVEN}  # once, not per step
    steps = sumo.drive(traci, ["car1"], controller)  # car2 goes back to SUMO
    assert set(steps) == {"car1"}
    assert modes["car2"][-1] == control.SPEED_MODE_SUMO and "car2" not in traci.vehicle.commanded
    del traci.vehicle.pos["car1"], traci.vehicle.speed["car1"]  # car1 left the network
    assert sumo.drive(traci, ["car1"], controller) == {}


def test_a_step_the_envelope_refuses_is_left_to_sumo() -> None:
    traci = FakeTraci()
    traci.vehicle.pos["car1"] = traci.vehicle.pos["lead"] - 4.5 - 1.0  # 1 m behind the leader
    traci.vehicle.speed["car1"] = 15.0  # and closing at 3 m/s
    steps = sumo.drive(traci, DRIVEN, idm_controller())
    assert steps["car1"].intervened and math.isnan(steps["car1"].accel)
    assert not steps["car2"].intervened
    assert "car1" not in traci.vehicle.commanded


def test_a_reaction_delay_is_kept_per_vehicle_between_calls() -> None:
    """With 0.3 s of delay at dt 0.1 the controller acts on the state of three steps before:
    the same answers as its DelayedController fed the states drive() saw."""
    controller = idm_controller(reaction_delay_s=0.3)
    traci = FakeTraci()
    line = controller.driven(0.1)
    seen, got = [], []
    prev = 0.0
    for k in range(15):
        v = traci.vehicle.speed["car1"]
        leader, gap = traci.vehicle.getLeader("car1", 250.0) or ("", math.nan)
        state = (gap + 2.5, v, traci.vehicle.speed[leader], prev)
        seen.append(float(line.act(*state)))
        step = sumo.drive(traci, DRIVEN, controller)["car1"]
        got.append(step.requested)
        prev = step.accel
        traci.vehicle.advance(k)
    np.testing.assert_allclose(got, seen, rtol=0, atol=1e-12)
