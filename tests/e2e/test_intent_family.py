"""GBIRL's Krauss controller end to end: a driver who drives as SUMO's Krauss does, recorded by
SUMO through the service, trained by a GBIRL job, served back into SUMO traffic.

Through ``persona serve`` on loopback with the embedded job workers, real SUMO, real SQLite.
"""

from __future__ import annotations

import numpy as np
import pytest

from service.bench.personas import MODEL_PERSONAS
from service.bench.synthetic import stop_and_go
from service.irl.artifact import Controller
from tests.conftest import start_service

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


def test_a_krauss_driver_gets_a_krauss_controller_that_drives_in_sumo(tmp_path) -> None:  # type: ignore[no-untyped-def]
    running = start_service(
        tmp_path / "data", env={"PERSONA_EXECUTOR": "local", "PERSONA_WORKERS": "2"}
    )
    try:
        client = running.client()
        leader = [float(x) for x in stop_and_go(300.0, 0.1, 0)]
        jobs = {}
        for model, params in (
            ("Krauss", MODEL_PERSONAS["Krauss"]["krauss-calm"]),
            ("IDM", MODEL_PERSONAS["IDM"]["normal"]),
        ):
            driver = client.create_driver(f"{model.lower()} driver")
            demo = client.record_persona(
                driver.id, model=model, params=params, duration_s=299.0, leader_profile=leader
            )
            jobs[model] = client.create_job(
                {
                    "kind": "train",
                    "driver_id": driver.id,
                    "demonstration_ids": [demo.id],
                    "algorithm": "gbirl",
                    "config": {},
                }
            )
        done = {m: client.wait_job(j["id"], timeout=900) for m, j in jobs.items()}
        assert all(j["status"] == "succeeded" for j in done.values()), done
        found = {c["job_id"]: c for c in client.list_controllers()["data"]}
        krauss = found[done["Krauss"]["id"]]
        idm = found[done["IDM"]["id"]]

        assert krauss["lineage"]["controller_kind"] == "krauss"
        assert krauss["metrics"]["intent_family_krauss"] == 1.0
        assert krauss["metrics"]["krauss_to_intent"] < 0.2
        assert set(krauss["parameters"]) == {"v0", "T", "s0", "a", "b", "bl"}
        # SUMO's persona: tau 1.6 s, decel 2.5 m/s^2, minGap 2.5 m
        assert krauss["parameters"]["T"]["value"] == pytest.approx(1.6, abs=0.15)
        assert krauss["parameters"]["b"]["value"] == pytest.approx(2.5, abs=0.3)
        assert idm["lineage"]["controller_kind"] == "qpolicy"
        assert idm["metrics"]["intent_family_krauss"] == 0.0

        artifact = Controller.from_bytes(
            client._http.get(f"/v1/controllers/{krauss['id']}/download").content
        )
        assert artifact.kind == "krauss"
        assert np.isfinite(artifact.act(gap=15.0, speed=10.0, leader_speed=8.0))

        session = client.create_session(
            "ring_road", seed=2, ego={"controller_id": krauss["id"], "depart_speed": 5.0}
        )
        try:
            with client.stream(session.id) as stream:
                speeds = []
                for _ in range(400):
                    obs = stream.step()
                    assert not obs["collision"], obs
                    speeds.append(obs["speed"])
            assert max(speeds) > 3.0, "the Krauss controller drove"
        finally:
            client.delete_session(session.id)
    finally:
        running.stop()
