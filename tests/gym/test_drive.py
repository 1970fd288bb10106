"""drive(): Persona controllers in a SUMO simulation of the user's own, through TraCI."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
from persona_client.sumo import drive, load_controller

from service.irl import Controller
from service.sim.scenarios import find_sumo_binary

pytestmark = [pytest.mark.sumo, pytest.mark.slow]  # 900 TraCI steps over a socket

DT = 0.1
IDM = {"v0": 28.0, "T": 1.4, "s0": 2.0, "a": 1.2, "b": 1.8}
DRIVEN = ["car2", "car3"]


def straight_road(tmp: Path) -> Path:
    """A 3 km single-lane road built with netconvert from plain nodes and edges, and five
    cars: a slow one ahead (which brakes hard once) and four faster ones behind it."""
    (tmp / "road.nod.xml").write_text(
        '<nodes><node id="a" x="0" y="0"/><node id="b" x="3000" y="0"/></nodes>'
    )
    (tmp / "road.edg.xml").write_text(
        '<edges><edge id="ab" from="a" to="b" numLanes="1" speed="33.0"/></edges>'
    )
    subprocess.run(
        [
            find_sumo_binary("netconvert"),
            "--node-files", str(tmp / "road.nod.xml"),
            "--edge-files", str(tmp / "road.edg.xml"),
            "-o", str(tmp / "road.net.xml"),
        ],
        check=True,
        capture_output=True,
    )  # fmt: skip
    cars = "".join(
        f'<vehicle id="car{i}" type="{"slow" if i == 0 else "car"}" route="r" '
        f'depart="{i * 4}" departSpeed="max"/>'
        for i in range(5)
    )
    (tmp / "road.rou.xml").write_text(
        "<routes>"
        '<vType id="slow" maxSpeed="14" accel="2" decel="6" sigma="0"/>'
        '<vType id="car" maxSpeed="30" accel="2.5" decel="4.5" sigma="0"/>'
        f'<route id="r" edges="ab"/>{cars}</routes>'
    )
    return tmp


def test_two_vehicles_follow_the_controller_without_collision(tmp_path: Path) -> None:
    import traci

    net = straight_road(tmp_path)
    controller = Controller(
        algorithm="idm", kind="idm", parameters={k: {"value": v} for k, v in IDM.items()}
    )
    (tmp_path / "ctl.npz").write_bytes(controller.to_bytes())
    controller = load_controller(tmp_path / "ctl.npz")
    traci.start(
        [
            find_sumo_binary("sumo"),
            "-n", str(net / "road.net.xml"),
            "-r", str(net / "road.rou.xml"),
            "--step-length", str(DT),
            "--collision.action", "warn",
            "--collision.mingap-factor", "0",
            "--no-step-log", "true",
        ]
    )  # fmt: skip
    followed = commanded = 0
    min_gap = math.inf
    prev = dict.fromkeys(DRIVEN, 0.0)
    try:
        for k in range(900):
            if k == 300:
                traci.vehicle.slowDown("car0", 4.0, 3.0)  # the slow car brakes: a real test
            present = set(traci.vehicle.getIDList())
            before = {}
            for vid in DRIVEN:
                if vid not in present:
                    continue
                leader = traci.vehicle.getLeader(vid, 250.0)
                gap = leader[1] + traci.vehicle.getMinGap(vid) if leader and leader[0] else None
                vl = traci.vehicle.getSpeed(leader[0]) if gap is not None else None
                v = traci.vehicle.getSpeed(vid)
                # The controller's own answer, computed here independently of drive().
                wanted = controller.act(gap, v, vl, prev[vid])
                before[vid] = (v, wanted, gap)
                if gap is not None:
                    min_gap = min(min_gap, gap)
            steps = drive(traci, DRIVEN, controller)
            traci.simulationStep()
            assert traci.simulation.getCollidingVehiclesNumber() == 0, f"collision at step {k}"
            for vid, (v, wanted, gap) in before.items():
                step = steps[vid]
                v_next = traci.vehicle.getSpeed(vid)
                prev[vid] = (v_next - v) / DT
                if step.intervened:
                    continue
                commanded += 1
                limited = min(max(wanted, -9.0), 3.0, (30.0 - v) / DT)
                assert step.accel == pytest.approx(limited, abs=1e-9)
                assert prev[vid] == pytest.approx(step.accel, abs=1e-6)  # SUMO applied it
                followed += gap is not None
    finally:
        traci.close()
    assert commanded > 1000 and followed > 800  # both cars, mostly behind a leader
    assert min_gap > 0.5
    assert np.isfinite(min_gap)
