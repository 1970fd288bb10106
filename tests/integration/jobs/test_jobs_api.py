"""The jobs API without execution: validation, ownership, idempotency, quotas, listing."""

from __future__ import annotations

import pytest

from tests.integration.jobs.harness import Service, new_account, new_driver_with_demo, read_sse

pytestmark = pytest.mark.timeout(180)


def record_body(driver_id: str, **extra: object) -> dict[str, object]:
    return {"kind": "record", "driver_id": driver_id, "duration_s": 30, **extra}


def test_submit_get_list_and_cross_account(api_only: Service) -> None:
    alice, bob = new_account(api_only, "alice"), new_account(api_only, "bob")
    driver_id, _ = new_driver_with_demo(alice, seconds=20)
    response = alice.post("/v1/jobs", json=record_body(driver_id))
    assert response.status_code == 202, response.text
    job = response.json()
    assert job["status"] == "queued" and job["kind"] == "record" and job["attempts"] == 0
    assert response.headers["location"] == f"/v1/jobs/{job['id']}"
    assert alice.get(f"/v1/jobs/{job['id']}").json()["id"] == job["id"]

    listed = alice.get("/v1/jobs", params={"status": "queued", "kind": "record"}).json()
    assert listed["count"] == 1 and listed["data"][0]["id"] == job["id"]
    assert alice.get("/v1/jobs", params={"kind": "train"}).json()["count"] == 0
    assert alice.get("/v1/jobs", params={"driver_id": driver_id}).json()["count"] == 1
    assert alice.get("/v1/jobs", params={"status": "bogus"}).status_code == 422

    # Another account sees nothing, and cannot use alice's driver.
    assert bob.get(f"/v1/jobs/{job['id']}").status_code == 404
    assert bob.post(f"/v1/jobs/{job['id']}/cancel").status_code == 404
    assert bob.get(f"/v1/jobs/{job['id']}/events").status_code == 404
    assert bob.get("/v1/jobs").json()["count"] == 0
    assert bob.post("/v1/jobs", json=record_body(driver_id)).status_code == 404


def test_pagination(api_only: Service) -> None:
    client = new_account(api_only, "pager")
    driver_id, _ = new_driver_with_demo(client, seconds=20)
    ids = [
        client.post("/v1/jobs", json=record_body(driver_id, seed=i)).json()["id"] for i in range(3)
    ]
    page1 = client.get("/v1/jobs", params={"limit": 2}).json()
    page2 = client.get("/v1/jobs", params={"limit": 2, "offset": 2}).json()
    assert page1["count"] == page2["count"] == 3
    assert len(page1["data"]) == 2 and len(page2["data"]) == 1
    assert {j["id"] for j in page1["data"] + page2["data"]} == set(ids)


def test_idempotency(api_only: Service) -> None:
    client = new_account(api_only, "idem")
    driver_id, _ = new_driver_with_demo(client, seconds=20)
    body = record_body(driver_id)
    first = client.post("/v1/jobs", json=body, headers={"Idempotency-Key": "k-1"})
    again = client.post("/v1/jobs", json=body, headers={"Idempotency-Key": "k-1"})
    assert first.status_code == 202 and again.status_code in (200, 202)
    assert again.json()["id"] == first.json()["id"]
    other = client.post(
        "/v1/jobs", json=record_body(driver_id, seed=7), headers={"Idempotency-Key": "k-1"}
    )
    assert other.status_code == 409, other.text
    assert "Idempotency-Key" in other.json()["detail"]
    fresh = client.post("/v1/jobs", json=body, headers={"Idempotency-Key": "k-2"})
    assert fresh.status_code == 202 and fresh.json()["id"] != first.json()["id"]
    # Keys are per account: another account's identical key is a different job.
    other_account = new_account(api_only, "idem2")
    other_driver, _ = new_driver_with_demo(other_account, seconds=20)
    response = other_account.post(
        "/v1/jobs", json=record_body(other_driver), headers={"Idempotency-Key": "k-1"}
    )
    assert response.status_code == 202
    assert client.get("/v1/jobs").json()["count"] == 2


def test_quota_429(api_only: Service) -> None:
    client = new_account(api_only, "greedy")
    driver_id, _ = new_driver_with_demo(client, seconds=20)
    for seed in range(3):  # PERSONA_MAX_QUEUED_JOBS_PER_ACCOUNT=3
        assert client.post("/v1/jobs", json=record_body(driver_id, seed=seed)).status_code == 202
    response = client.post("/v1/jobs", json=record_body(driver_id, seed=9))
    assert response.status_code == 429, response.text
    assert response.json()["error"] == "too_many_requests"
    assert "3 queued" in response.json()["detail"] and "limit 3" in response.json()["detail"]
    # Cancelling one frees a place; other accounts are not affected.
    first = client.get("/v1/jobs").json()["data"][0]["id"]
    cancelled = client.post(f"/v1/jobs/{first}/cancel").json()
    assert cancelled["status"] == "cancelled"
    assert client.post("/v1/jobs", json=record_body(driver_id, seed=9)).status_code == 202
    neighbour = new_account(api_only, "neighbour")
    their_driver, _ = new_driver_with_demo(neighbour, seconds=20)
    assert neighbour.post("/v1/jobs", json=record_body(their_driver)).status_code == 202


def test_validation_422(api_only: Service) -> None:
    client = new_account(api_only, "strict")
    driver_id, demo_id = new_driver_with_demo(client, seconds=20)
    cases = [
        {"kind": "nope", "driver_id": driver_id},
        {"driver_id": driver_id},
        record_body(driver_id, duration_s=-1),
        record_body(driver_id, unknown_field=1),
        record_body(driver_id, scenario="no_such_scenario"),
        {"kind": "train", "driver_id": driver_id, "demonstration_ids": []},
        {
            "kind": "train",
            "driver_id": driver_id,
            "demonstration_ids": [demo_id],
            "algorithm": "no_such_algorithm",
        },
        {
            "kind": "train",
            "driver_id": driver_id,
            "demonstration_ids": [demo_id],
            "algorithm": "idm",
            "config": {"no_such_key": 1},
        },
    ]
    for body in cases:
        response = client.post("/v1/jobs", json=body)
        assert response.status_code == 422, (body, response.text)
        assert response.json()["error"] == "invalid_input"
    # Ownership: a missing demonstration or driver is 404, not 422.
    response = client.post(
        "/v1/jobs",
        json={
            "kind": "train",
            "driver_id": driver_id,
            "demonstration_ids": ["dem_missing"],
            "algorithm": "idm",
        },
    )
    assert response.status_code == 404, response.text
    assert client.post("/v1/jobs", json=record_body("drv_missing")).status_code == 404
    assert client.get("/v1/jobs").json()["count"] == 0  # nothing was queued


def test_cancel_queued_and_events(api_only: Service) -> None:
    client = new_account(api_only, "canceller")
    driver_id, _ = new_driver_with_demo(client, seconds=20)
    job = client.post("/v1/jobs", json=record_body(driver_id)).json()
    # follow=false: what is there now, then the stream ends.
    events = read_sse(client, f"/v1/jobs/{job['id']}/events?follow=false", timeout=30)
    assert [kind for kind, _ in events] == ["status", "end"]
    first_id = events[0][1]["id"]

    cancelled = client.post(f"/v1/jobs/{job['id']}/cancel")
    assert cancelled.status_code == 200 and cancelled.json()["status"] == "cancelled"
    assert client.post(f"/v1/jobs/{job['id']}/cancel").json()["status"] == "cancelled"
    # The job is finished: the stream ends without follow; ?after skips what was seen.
    events = read_sse(client, f"/v1/jobs/{job['id']}/events?after={first_id}", timeout=30)
    assert events[0][1]["data"]["status"] == "cancelled"
    assert events[-1] == ("end", {"job_id": job["id"], "status": "cancelled"})
    assert client.get("/v1/jobs/job_missing/events").status_code == 404
