"""Jobs through the real service and its executors (local processes, Ray tasks).

Slow jobs are real work, not test-only kinds: a synthetic persona recording of two hours
of driving on the ring road (``record`` with duration_s=7200) keeps SUMO busy for seconds.
"""

from __future__ import annotations

import os
import signal
import time
from datetime import datetime
from pathlib import Path

import pytest
import sqlalchemy as sa

from tests.integration.jobs.conftest import ServiceFactory
from tests.integration.jobs.harness import (
    TERMINAL,
    new_account,
    new_driver_with_demo,
    past,
    pid_alive,
    process_tree,
    read_sse,
    wait_job,
    wait_until,
    wait_worker,
)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

LONG = 7200.0  # s of simulated driving: several seconds of SUMO


def record(client, driver_id: str, duration_s: float, **extra: object) -> dict:
    # The ring road never runs out of road (the leader_replay leader leaves after ~45 min).
    scenario = "ring_road" if duration_s >= LONG else "leader_replay"
    body = {
        "kind": "record",
        "driver_id": driver_id,
        "duration_s": duration_s,
        "scenario": scenario,
        **extra,
    }
    response = client.post("/v1/jobs", json=body)
    assert response.status_code == 202, response.text
    return response.json()


def controllers_of(data_dir: Path, job_id: str) -> int:
    engine = sa.create_engine(f"sqlite:///{data_dir / 'persona.db'}")
    try:
        with engine.connect() as conn:
            return int(
                conn.execute(
                    sa.text("SELECT count(*) FROM controllers WHERE job_id = :j"), {"j": job_id}
                ).scalar_one()
            )
    finally:
        engine.dispose()


def irl_available() -> bool:
    try:
        from service.irl import ALGORITHMS  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not irl_available(), reason="service.irl is not installed")
def test_train_succeeds_with_progress_and_one_controller(make_service: ServiceFactory) -> None:
    service = make_service()
    client = new_account(service, "trainer")
    driver_id, demo_id = new_driver_with_demo(client, seconds=90)
    response = client.post(
        "/v1/jobs",
        json={
            "kind": "train",
            "driver_id": driver_id,
            "demonstration_ids": [demo_id],
            "algorithm": "idm",
            "config": {},
        },
    )
    assert response.status_code == 202, response.text
    job_id = response.json()["id"]
    events = read_sse(client, f"/v1/jobs/{job_id}/events", timeout=240)
    job = client.get(f"/v1/jobs/{job_id}").json()
    assert job["status"] == "succeeded", job
    assert job["progress"] == 1.0 and job["attempts"] == 1
    assert job["result"]["controller_id"].startswith("ctl_")
    assert job["result"]["controller"] == f"/v1/controllers/{job['result']['controller_id']}"
    statuses = [data["data"]["status"] for kind, data in events if kind == "status"]
    assert statuses == ["queued", "running", "succeeded"]
    progress_times = [
        datetime.fromisoformat(d["at"]).timestamp() for kind, d in events if kind == "progress"
    ]
    assert progress_times
    # Throttled: at most ~4 progress writes per second (5 in any 1 s window, edges included).
    assert max(sum(1 for u in progress_times if t <= u < t + 1) for t in progress_times) <= 5
    assert events[-1][0] == "end"
    assert controllers_of(service.data_dir, job_id) == 1
    # The driver's first controller became the current one.
    driver = client.get(f"/v1/drivers/{driver_id}").json()
    assert driver["current_controller_id"] == job["result"]["controller_id"]


def test_record_job_produces_a_demonstration(make_service: ServiceFactory) -> None:
    service = make_service()
    client = new_account(service, "recorder")
    driver_id, _ = new_driver_with_demo(client, seconds=20)
    job = record(client, driver_id, 60.0, params={"tau": 1.5})
    job = wait_job(client, job["id"], 120)
    assert job["status"] == "succeeded", job
    demo = client.get(job["links"]["demonstration"]).json()
    assert demo["source"] == "persona" and demo["meta"]["job_id"] == job["id"]
    assert demo["rows"] == 600


def test_a_record_job_over_the_storage_quota_fails_and_stores_nothing(
    make_service: ServiceFactory,
) -> None:
    service = make_service(PERSONA_MAX_ACCOUNT_DEMONSTRATIONS="1")
    client = new_account(service, "over-quota")
    driver_id, _ = new_driver_with_demo(client, seconds=20)  # the one demonstration allowed
    job = wait_job(client, record(client, driver_id, 5.0)["id"], 120)
    assert job["status"] == "failed", job
    assert "demonstrations" in job["error"], job["error"]
    assert client.get("/v1/demonstrations").json()["count"] == 1


def test_cancel_running_job_ends_its_processes(make_service: ServiceFactory) -> None:
    service = make_service()
    client = new_account(service, "cancel")
    driver_id, _ = new_driver_with_demo(client, seconds=20)
    job = record(client, driver_id, LONG)
    running = wait_worker(client, job["id"])
    pid = running["worker"]["pid"]
    # The job has started its SUMO process (a child of the job process).
    tree = wait_until(lambda: len(found := process_tree(pid)) > 1 and found, 30)
    assert pid_alive(pid)
    started = time.monotonic()
    response = client.post(f"/v1/jobs/{job['id']}/cancel")
    assert response.status_code == 200, response.text
    wait_until(lambda: not any(pid_alive(p) for p in tree), 5.0, every=0.05)
    final = wait_job(client, job["id"], 5.0)
    assert time.monotonic() - started < 5.5
    assert final["status"] == "cancelled" and final["attempts"] == 1
    # No retry comes later. One could only come from the supervisor requeueing the
    # cancelled attempt's lease, which ran out at the latest a lease after the job ended:
    # wait, by the service's own clock, until then and a supervisor pass (1 s) more.
    wait_until(lambda: past(client, final["finished_at"], seconds=4.0 + 1.0), 30)
    final = client.get(f"/v1/jobs/{job['id']}").json()
    assert final["status"] == "cancelled" and final["attempts"] == 1
    assert final["result"] == {}


def test_killed_worker_is_retried(make_service: ServiceFactory) -> None:
    service = make_service()
    client = new_account(service, "killer")
    driver_id, _ = new_driver_with_demo(client, seconds=20)
    job = record(client, driver_id, LONG)
    running = wait_worker(client, job["id"])
    # Killed while it works, not while it starts: it has begun simulating.
    wait_until(lambda: client.get(f"/v1/jobs/{job['id']}").json()["phase"] == "simulating", 30)
    os.kill(running["worker"]["pid"], signal.SIGKILL)
    killed = time.monotonic()
    lease = 4.0

    def moved_on() -> dict | None:
        current = client.get(f"/v1/jobs/{job['id']}").json()
        if current["attempts"] >= 2 or current["status"] in TERMINAL:
            return current
        return None

    # Never stuck running: within 2x the lease the job has a new attempt (or is done).
    wait_until(moved_on, 2 * lease)
    assert time.monotonic() - killed < 2 * lease + 0.5
    final = wait_job(client, job["id"], 120)
    assert final["status"] == "succeeded", (final["error"], final["attempts"])
    assert final["attempts"] == 2
    demos = client.get("/v1/demonstrations", params={"driver_id": driver_id}).json()
    assert demos["count"] == 2  # the uploaded one + exactly one recording
    events = read_sse(client, f"/v1/jobs/{job['id']}/events", timeout=30)
    messages = [d["data"].get("message", "") for k, d in events if k == "status"]
    # local: "killed by signal SIGKILL"; Ray: "WorkerCrashedError".
    assert any(m.startswith("requeued: ") for m in messages), messages


def test_killed_worker_fails_after_retry_limit(make_service: ServiceFactory) -> None:
    service = make_service(PERSONA_MAX_ATTEMPTS="1")
    client = new_account(service, "killer1")
    driver_id, _ = new_driver_with_demo(client, seconds=20)
    job = record(client, driver_id, LONG)
    running = wait_worker(client, job["id"])
    os.kill(running["worker"]["pid"], signal.SIGKILL)
    final = wait_job(client, job["id"], 8.0)
    assert final["status"] == "failed", final
    assert "gave up after 1 attempts" in final["error"]
    assert final["attempts"] == 1


def test_timeout_fails_the_job(make_service: ServiceFactory) -> None:
    service = make_service(PERSONA_JOB_TIMEOUT_S="3")
    client = new_account(service, "slow")
    driver_id, _ = new_driver_with_demo(client, seconds=20)
    job = record(client, driver_id, LONG)
    running = wait_worker(client, job["id"])
    final = wait_job(client, job["id"], 20)
    assert final["status"] == "failed" and "timed out" in final["error"], final
    wait_until(lambda: not pid_alive(running["worker"]["pid"]), 5.0)


@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM"])
def test_restart_loses_no_job(make_service: ServiceFactory, how: str) -> None:
    service = make_service(PERSONA_WORKERS="1")
    client = new_account(service, f"restart-{how}")
    driver_id, _ = new_driver_with_demo(client, seconds=20)
    jobs = [record(client, driver_id, LONG if i == 0 else 300.0, seed=i) for i in range(3)]
    running = wait_worker(client, jobs[0]["id"])
    assert [client.get(f"/v1/jobs/{j['id']}").json()["status"] for j in jobs[1:]] == [
        "queued",
        "queued",
    ]
    service.stop(getattr(signal, how))
    # The job process does not outlive its service.
    wait_until(lambda: not pid_alive(running["worker"]["pid"]), 10.0)

    restarted = make_service(PERSONA_WORKERS="2")
    client = restarted.client(client.headers["Authorization"].split()[1])
    finals = [wait_job(client, j["id"], 150) for j in jobs]
    assert [f["status"] for f in finals] == ["succeeded"] * 3, finals
    # A graceful stop gives the job back without using up a retry; a crash leaves it to the
    # restarted service, which counts the lost attempt. Any other requeue (an attempt of the
    # restarted service lost on a loaded machine) is a retry of its own, named in the events.
    events = read_sse(client, f"/v1/jobs/{jobs[0]['id']}/events", timeout=30)
    requeues = [
        m
        for k, d in events
        if k == "status" and (m := d["data"].get("message", "")).startswith("requeued: ")
    ]
    stopped, restarted_while_running = "requeued: service stopped", "requeued: service restarted"
    if how == "SIGTERM":
        assert stopped in requeues, requeues
        assert not any(m.startswith(restarted_while_running) for m in requeues), requeues
        expected = 1 + len([m for m in requeues if m != stopped])
    else:
        assert any(m.startswith(restarted_while_running) for m in requeues), requeues
        expected = 1 + len(requeues)
    assert finals[0]["attempts"] == expected, (finals[0]["attempts"], requeues)
    demos = client.get("/v1/demonstrations", params={"driver_id": driver_id}).json()
    assert demos["count"] == 4


def test_hung_worker_loses_its_lease(make_service: ServiceFactory, executor: str) -> None:
    """A worker that stops heartbeating (SIGSTOP: alive but frozen) is found by its lease
    alone: requeued within 2x the lease, the frozen process is killed, a new attempt runs."""
    service = make_service()
    client = new_account(service, "hung")
    driver_id, _ = new_driver_with_demo(client, seconds=20)
    job = record(client, driver_id, LONG)
    running = wait_worker(client, job["id"])
    pid = running["worker"]["pid"]
    os.kill(pid, signal.SIGSTOP)
    stopped = time.monotonic()
    lease = 4.0
    try:
        moved = wait_until(
            lambda: (j := client.get(f"/v1/jobs/{job['id']}").json())["attempts"] >= 2 and j,
            2 * lease + 1,
        )
        assert time.monotonic() - stopped < 2 * lease + 1
        assert moved["status"] in ("queued", "running", "succeeded"), moved
        if executor == "local":
            # Ray cannot force-cancel a frozen worker until it runs again (SIGCONT below);
            # it is fenced off by its lost lease either way.
            wait_until(lambda: not pid_alive(pid), 5.0)
    finally:
        if pid_alive(pid):
            os.kill(pid, signal.SIGCONT)
    final = wait_job(client, job["id"], 120)
    assert final["status"] == "succeeded", (final["error"], final["attempts"])
    assert final["attempts"] == 2
