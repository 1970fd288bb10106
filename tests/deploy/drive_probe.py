"""Run where only the client is installed (``persona-client[sumo]``): load controller
artifacts with the client's runtime, evaluate their policy on fixed states and drive two
vehicles of a TraCI-like simulation with ``drive()``. Prints JSON; imports nothing of the
service (the caller checks it is not even importable).

    python drive_probe.py STATES_JSON ARTIFACT...        # artifacts are file paths
    python drive_probe.py STATES_JSON --download URL KEY CONTROLLER_ID
"""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np
from persona_client.sumo import drive, load_controller

DT = 0.1
LENGTH, MIN_GAP = 4.5, 2.5
DRIVEN = ["car1", "car2"]


class Vehicles:
    """The part of TraCI's ``vehicle`` domain drive() uses, on one straight lane: a leader
    that brakes and recovers, and two cars behind it; a car SUMO drives keeps a safe speed."""

    def __init__(self) -> None:
        self.pos = {"lead": 150.0, "car1": 100.0, "car2": 60.0}
        self.speed = {"lead": 12.0, "car1": 13.0, "car2": 14.0}
        self.commanded: dict[str, float] = {}

    def getIDList(self) -> list[str]:  # noqa: N802 - TraCI's names
        return list(self.pos)

    def getSpeed(self, vid: str) -> float:  # noqa: N802
        return self.speed[vid]

    def getMinGap(self, vid: str) -> float:  # noqa: N802
        return MIN_GAP

    def getMaxSpeed(self, vid: str) -> float:  # noqa: N802
        return 30.0

    def getLeader(self, vid: str, dist: float) -> tuple[str, float] | None:  # noqa: N802
        ahead = [(o, p - LENGTH - self.pos[vid] - MIN_GAP) for o, p in self.pos.items()]
        ahead = [a for a in ahead if self.pos[a[0]] > self.pos[vid] and a[1] <= dist]
        return min(ahead, key=lambda a: a[1]) if ahead else None

    def setSpeedMode(self, vid: str, mode: int) -> None:  # noqa: N802
        pass

    def setSpeed(self, vid: str, speed: float) -> None:  # noqa: N802
        if speed < 0:
            self.commanded.pop(vid, None)
        else:
            self.commanded[vid] = speed

    def advance(self, k: int) -> float:
        """One step; returns the smallest bumper-to-bumper gap after it."""
        new = dict(self.speed)
        new["lead"] = max(0.0, self.speed["lead"] + (-3.0 if 100 <= k < 130 else 0.5) * DT)
        new["lead"] = min(new["lead"], 14.0)
        for vid in DRIVEN:
            if vid in self.commanded:
                new[vid] = self.commanded[vid]
            else:  # SUMO's car-following, roughly: never faster than its leader
                leader = self.getLeader(vid, 250.0)
                new[vid] = min(self.speed[vid], self.speed[leader[0]] if leader else 30.0)
        for vid in self.pos:
            self.pos[vid] += 0.5 * (self.speed[vid] + new[vid]) * DT
        self.speed = new
        order = sorted(self.pos.values())
        return min(b - a - LENGTH for a, b in zip(order, order[1:], strict=False))


class Simulation:
    @staticmethod
    def getDeltaT() -> float:  # noqa: N802
        return DT


class FakeTraci:
    def __init__(self) -> None:
        self.vehicle = Vehicles()
        self.simulation = Simulation()


def probe(controller: Any, states: np.ndarray) -> dict[str, Any]:
    traci = FakeTraci()
    accels: dict[str, list[float]] = {vid: [] for vid in DRIVEN}
    interventions, min_gap = 0, float("inf")
    for k in range(300):
        steps = drive(traci, DRIVEN, controller)
        for vid, step in steps.items():
            accels[vid].append(step.accel)
            interventions += step.intervened
        min_gap = min(min_gap, traci.vehicle.advance(k))
    actions = controller.act_batch(states[:, 0], states[:, 1], states[:, 2], states[:, 3])
    return {
        "act_batch": [float(a) for a in actions],
        "accels": accels,
        "interventions": interventions,
        "min_gap": min_gap,
        "reaction_delay_s": controller.reaction_delay_s,
    }


def main() -> None:
    states = np.array(json.loads(sys.argv[1]), float)
    if sys.argv[2] == "--download":
        from persona_client import Client

        url, key, controller_id = sys.argv[3:6]
        with Client(url, key) as client:
            sources: dict[str, Any] = {controller_id: client.download_controller(controller_id)}
    else:
        sources = {path: path for path in sys.argv[2:]}
    print(json.dumps({name: probe(load_controller(src), states) for name, src in sources.items()}))


if __name__ == "__main__":
    main()
