"""``persona worker``: the executor without the API, on the same database and data dir.

The API runs with ``PERSONA_EXECUTOR=none`` (it only queues); a separate ``persona worker``
process claims and runs the job, as the compose file deploys it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from tests.integration.jobs.harness import Service, new_account, new_driver_with_demo, wait_job

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]


def test_separate_worker_runs_the_api_s_jobs(tmp_path, database_url) -> None:  # type: ignore[no-untyped-def]
    env = {"PERSONA_DATABASE_URL": database_url} if database_url else {}
    api = Service(tmp_path / "data", PERSONA_EXECUTOR="none", **env).start()
    worker = None
    try:
        client = new_account(api, "scale-out")
        driver_id, demo_id = new_driver_with_demo(client, seconds=60)
        job = client.post(
            "/v1/jobs",
            json={
                "kind": "train",
                "driver_id": driver_id,
                "demonstration_ids": [demo_id],
                "algorithm": "idm_default",
            },
        ).json()
        assert client.get(f"/v1/jobs/{job['id']}").json()["status"] == "queued"
        worker_env = {
            **os.environ,
            "PERSONA_DATA_DIR": str(api.data_dir),
            "PERSONA_EXECUTOR": "local",
            "PERSONA_WORKERS": "1",
            **env,
        }
        worker = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "worker"],
            env=worker_env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        done = wait_job(client, job["id"], timeout=120)
        assert done["status"] == "succeeded", done
        assert done["result"]["controller_id"].startswith("ctl_")
        worker.send_signal(signal.SIGTERM)
        assert worker.wait(30) == 0
    finally:
        if worker and worker.poll() is None:
            worker.kill()
        api.stop()
