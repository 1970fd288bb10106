"""Finding 6 (deletion) of the hardening review: deleting a demonstration left its blob on
disk, a deleted driver's job artifacts stayed downloadable, and deleting a driver during its
job crashed the job on a foreign key (it was retried until it gave up).

Reproduced first against the service as it was (the blob file stayed, the artifact answered
200, the job ended ``failed`` after 3 attempts), these check through the real service that
deletion deletes: rows, unshared blobs, artifacts; and that a job whose driver goes away ends
once, cleanly.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import sqlalchemy as sa

from tests.conftest import RunningService, idm_follower
from tests.integration.jobs.harness import (
    Service,
    new_account,
    new_driver_with_demo,
    wait_job,
    wait_worker,
)


@pytest.fixture
def jobs_service(tmp_path: Path) -> Iterator[Service]:
    """The real service with its local executor (deletion happens in the API, so one
    executor is enough)."""
    service = Service(tmp_path / "jobs").start()
    yield service
    service.stop()


def _blob(data_dir: Path, sha: str) -> Path:
    return data_dir / "blobs" / sha[:2] / sha


def _bearer(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


def test_a_demonstrations_blob_goes_with_its_last_reference(app_client, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    csv = idm_follower(80).to_csv(index=False)
    demos = []
    for name in ("alice", "bob"):  # identical bytes from two accounts share one blob
        key = app_client.post("/v1/accounts", json={"name": name}).json()["api_key"]
        driver = app_client.post("/v1/drivers", json={"name": name}, headers=_bearer(key))
        demo = app_client.post(
            f"/v1/drivers/{driver.json()['id']}/demonstrations",
            content=csv,
            headers={**_bearer(key), "Content-Type": "text/csv"},
        ).json()
        demos.append((key, demo))
    (alice, first), (bob, second) = demos
    assert first["sha256"] == second["sha256"]
    blob = _blob(tmp_path / "data", first["sha256"])
    assert blob.is_file()
    assert (
        app_client.delete(f"/v1/demonstrations/{first['id']}", headers=_bearer(alice)).status_code
        == 204
    )
    assert blob.is_file()  # bob's demonstration still points at it
    download = app_client.get(f"/v1/demonstrations/{second['id']}/download", headers=_bearer(bob))
    assert download.status_code == 200 and download.headers["X-Content-SHA256"] == second["sha256"]
    assert (
        app_client.delete(f"/v1/demonstrations/{second['id']}", headers=_bearer(bob)).status_code
        == 204
    )
    assert not blob.exists()
    assert not list((tmp_path / "data" / "blobs").rglob(f"*{first['sha256']}*"))  # no trash left


def test_deleting_a_driver_cancels_its_queued_jobs_and_deletes_its_data(
    service: RunningService,
) -> None:
    with service.client() as admin:
        key = admin.create_account("leaver").api_key
    with httpx.Client(base_url=service.url, headers=_bearer(key), timeout=60) as client:
        driver_id, demo_id = new_driver_with_demo(client, seconds=20)
        sha = client.get(f"/v1/demonstrations/{demo_id}").json()["sha256"]
        body = {"kind": "record", "driver_id": driver_id, "duration_s": 5}
        job = client.post("/v1/jobs", json=body).json()  # PERSONA_EXECUTOR=none: stays queued
        assert job["status"] == "queued"
        assert client.delete(f"/v1/drivers/{driver_id}").status_code == 204
        assert client.get(f"/v1/drivers/{driver_id}").status_code == 404
        assert client.get(f"/v1/demonstrations/{demo_id}").status_code == 404
        assert not _blob(service.data_dir, sha).exists()
        ended = client.get(f"/v1/jobs/{job['id']}").json()
        assert ended["status"] == "cancelled" and ended["attempts"] == 0
        assert ended["error"] == f"driver {driver_id} was deleted"
        # Its slot in the quota is free again, and nothing else was touched.
        assert client.get("/v1/jobs", params={"status": "queued"}).json()["count"] == 0


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_deleted_drivers_controllers_and_artifacts_are_gone(jobs_service: Service) -> None:
    service = jobs_service
    client = new_account(service, "trained")
    driver_id, demo_id = new_driver_with_demo(client, seconds=60)
    body = {"kind": "train", "driver_id": driver_id, "demonstration_ids": [demo_id]}
    job = client.post("/v1/jobs", json={**body, "algorithm": "idm", "config": {}}).json()
    job = wait_job(client, job["id"], 240)
    assert job["status"] == "succeeded", job
    controller = client.get(f"/v1/controllers/{job['result']['controller_id']}").json()
    (artifact,) = client.get(f"/v1/jobs/{job['id']}/artifacts").json()["data"]
    assert client.get(artifact["download"]).status_code == 200
    shas = [controller["sha256"], artifact["sha256"]]
    shas.append(client.get(f"/v1/demonstrations/{demo_id}").json()["sha256"])
    assert all(_blob(service.data_dir, sha).is_file() for sha in shas)

    assert client.delete(f"/v1/drivers/{driver_id}").status_code == 204
    for path in (
        artifact["download"],
        f"/v1/controllers/{controller['id']}",
        f"/v1/controllers/{controller['id']}/download",
        f"/v1/jobs/{job['id']}",
        f"/v1/demonstrations/{demo_id}",
    ):
        response = client.get(path)
        assert response.status_code == 404, (path, response.text)
        assert response.json()["error"] == "not_found"
    assert not any(_blob(service.data_dir, sha).exists() for sha in shas)


@pytest.mark.slow
@pytest.mark.sumo
@pytest.mark.timeout(300)
def test_deleting_a_driver_during_its_job_ends_the_job_once(jobs_service: Service) -> None:
    service = jobs_service
    client = new_account(service, "impatient")
    driver_id, _ = new_driver_with_demo(client, seconds=20)
    body = {"kind": "record", "driver_id": driver_id, "duration_s": 7200, "scenario": "ring_road"}
    job = client.post("/v1/jobs", json=body).json()
    wait_worker(client, job["id"])
    assert client.delete(f"/v1/drivers/{driver_id}").status_code == 204
    final = wait_job(client, job["id"], 30)
    assert final["status"] == "cancelled" and final["attempts"] == 1, final
    assert final["result"] == {}
    assert client.get("/v1/demonstrations").json()["count"] == 0
    assert "Traceback" not in service.log() and "IntegrityError" not in service.log()


@pytest.mark.slow
@pytest.mark.sumo
@pytest.mark.timeout(300)
def test_a_driver_vanishing_under_a_running_job_fails_it_cleanly(jobs_service: Service) -> None:
    """The driver goes without the API (no cancel flag): the job's commit finds it gone and
    the job fails once, with the reason, instead of crashing and being retried."""
    service = jobs_service
    client = new_account(service, "vanishing")
    driver_id, _ = new_driver_with_demo(client, seconds=20)
    body = {"kind": "record", "driver_id": driver_id, "duration_s": 7200, "scenario": "ring_road"}
    job = client.post("/v1/jobs", json=body).json()
    wait_worker(client, job["id"])
    engine = sa.create_engine(f"sqlite:///{service.data_dir / 'persona.db'}")

    @sa.event.listens_for(engine, "connect")
    def _foreign_keys(connection, _record):  # type: ignore[no-untyped-def]
        connection.execute("PRAGMA foreign_keys=ON")

    try:
        with engine.begin() as conn:
            conn.execute(sa.text("DELETE FROM drivers WHERE id = :d"), {"d": driver_id})
    finally:
        engine.dispose()
    final = wait_job(client, job["id"], 120)
    assert final["status"] == "failed" and final["attempts"] == 1, final
    assert "could not store the results" in final["error"] and driver_id in final["error"]
    assert "IntegrityError" not in service.log()
