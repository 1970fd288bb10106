"""End to end through a real service (subprocess, local executor): a driver, a demonstration,
a trained controller, then POST /v1/runs on ring_road -> metrics, a downloadable FCD and the
run's plots."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.integration.jobs.harness import Service, new_account, new_driver_with_demo, wait_job

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


@pytest.fixture
def service(tmp_path: Path) -> Iterator[Service]:
    running = Service(tmp_path / "data", PERSONA_EXECUTOR="local").start()
    try:
        yield running
    finally:
        running.stop()


def train(client, driver_id: str, demo_id: str) -> str:  # type: ignore[no-untyped-def]
    response = client.post(
        "/v1/jobs",
        json={
            "kind": "train",
            "driver_id": driver_id,
            "demonstration_ids": [demo_id],
            "algorithm": "idm_default",
        },
    )
    assert response.status_code == 202, response.text
    job = wait_job(client, response.json()["id"], 120)
    assert job["status"] == "succeeded", job
    return str(job["result"]["controller_id"])


def test_run_on_ring_road_end_to_end(service: Service) -> None:
    client = new_account(service, "runner")
    driver_id, demo_id = new_driver_with_demo(client, seconds=30)
    controller_id = train(client, driver_id, demo_id)
    body = {
        "scenario": "ring_road",
        "controller_ids": [controller_id],
        "count": 5,
        "duration_s": 60,
        "seed": 1,
    }
    response = client.post("/v1/runs", json=body, headers={"Idempotency-Key": "ring-1"})
    assert response.status_code == 202, response.text
    job = response.json()
    assert job["kind"] == "run" and job["driver_id"] == driver_id
    assert response.headers["Location"] == f"/v1/runs/{job['id']}"
    # Same key, same body: the same job (200); same key, another body: 409.
    again = client.post("/v1/runs", json=body, headers={"Idempotency-Key": "ring-1"})
    assert again.status_code == 200 and again.json()["id"] == job["id"]
    other = client.post(
        "/v1/runs", json={**body, "count": 3}, headers={"Idempotency-Key": "ring-1"}
    )
    assert other.status_code == 409, other.text

    job = wait_job(client, job["id"], 150)
    assert job["status"] == "succeeded", job
    run = client.get(f"/v1/runs/{job['id']}")
    assert run.status_code == 200 and run.json()["status"] == "succeeded"
    result = run.json()["result"]
    metrics = result["metrics"]
    assert metrics["vehicles_controlled"] == 5 and len(result["vehicles"]) == 5
    assert metrics["collisions"]["total"] == 0
    assert metrics["wave"]["speed_std_mean"] is not None
    assert metrics["controller_ids"] == [controller_id]
    assert len(result["artifacts"]) == 2

    fcd = client.get(result["fcd"])
    assert fcd.status_code == 200, fcd.text
    assert fcd.headers["content-type"].startswith("application/xml")
    assert b"<libsumoConfiguration" not in fcd.content  # no server paths in the download
    root = ET.fromstring(fcd.content)
    assert root.tag == "fcd-export" and len(root.findall("timestep")) >= 590
    listed = client.get(f"/v1/jobs/{job['id']}/artifacts").json()
    plots = {"space_time.png", "distributions.png"}
    assert {a["name"] for a in listed["data"]} == {"fcd.xml", "metrics.json", *plots}
    assert {a["media_type"] for a in listed["data"] if a["name"] in plots} == {"image/png"}
    doc = client.get(result["metrics_json"]).json()
    assert len(doc["vehicles"]) == 5
    # The plots: listed in the result by name, downloadable PNGs.
    assert set(result["plots"]) == plots
    for url in result["plots"].values():
        image = client.get(url)
        assert image.status_code == 200, image.text
        assert image.headers["content-type"].startswith("image/png")
        assert image.content.startswith(b"\x89PNG\r\n\x1a\n") and len(image.content) > 5000

    # A train job is not a run; listing only shows runs.
    train_jobs = client.get("/v1/jobs", params={"kind": "train"}).json()["data"]
    assert client.get(f"/v1/runs/{train_jobs[0]['id']}").status_code == 404
    assert [r["id"] for r in client.get("/v1/runs").json()["data"]] == [job["id"]]


def test_run_requests_are_validated(service: Service) -> None:
    client = new_account(service, "validator")
    driver_id, demo_id = new_driver_with_demo(client, seconds=20)
    controller_id = train(client, driver_id, demo_id)
    base = {"scenario": "ring_road", "controller_ids": [controller_id], "duration_s": 10}
    cases = [
        ({**base}, 422),  # neither count nor share
        ({**base, "count": 2, "share": 0.5}, 422),  # both
        ({**base, "count": 2, "scenario": "no_such_road"}, 422),
        ({**base, "count": 2, "duration_s": 4000}, 422),
        ({**base, "count": 2, "controller_ids": []}, 422),
        ({**base, "count": 2, "extra": 1}, 422),
        ({**base, "count": 2, "kind": "train"}, 422),
        ({**base, "count": 2, "controller_ids": ["ctl_missing"]}, 404),
    ]
    for body, status in cases:
        response = client.post("/v1/runs", json=body)
        assert response.status_code == status, (body, response.text)
    # Another account's controller is answered like a missing one.
    stranger = new_account(service, "stranger")
    response = stranger.post("/v1/runs", json={**base, "count": 2})
    assert response.status_code == 404, response.text
    # The generic jobs endpoint takes runs too.
    response = client.post("/v1/jobs", json={**base, "kind": "run", "share": 0.5})
    assert response.status_code == 202, response.text
    assert wait_job(client, response.json()["id"], 120)["status"] == "succeeded"
