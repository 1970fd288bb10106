"""The client's typed methods, ``wait_for``, and where it finds the service and its key."""

from __future__ import annotations

import asyncio
import json
import os
import stat
from pathlib import Path
from typing import Any

import httpx
import pytest
from persona_client import (
    AsyncClient,
    AuthenticationError,
    Client,
    ConflictError,
    NotFoundError,
    TransportError,
    config_path,
    find_credentials,
    write_config,
)
from persona_client.models import JobPublic

from tests.conftest import ADMIN_KEY, idm_follower
from tests.support import AppTransport

EXAMPLE_CSV = Path(__file__).resolve().parents[3] / "examples" / "cars.csv"


@pytest.fixture
def clean_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    for name in ("PERSONA_API_KEY", "PERSONA_ADMIN_KEY", "PERSONA_URL"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    monkeypatch.setenv("PERSONA_DATA_DIR", str(tmp_path / "data"))
    return tmp_path


def test_keys_are_found_in_order(clean_env: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    url = "http://service:8000"
    found = find_credentials(url)
    assert found.api_key is None
    assert found.searched == [
        "PERSONA_API_KEY",
        "PERSONA_ADMIN_KEY",
        str(config_path()),
        str((clean_env / "data" / "admin.key").absolute()),
    ]
    (clean_env / "data").mkdir()
    (clean_env / "data" / "admin.key").write_text("pk_from_data_dir\n")
    assert find_credentials(url).api_key == "pk_from_data_dir"
    path = write_config(url, "pk_from_login")
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert find_credentials(url + "/").api_key == "pk_from_login"
    # The stored key belongs to its URL: another service does not get it.
    assert find_credentials("http://elsewhere:8000").api_key == "pk_from_data_dir"
    monkeypatch.setenv("PERSONA_API_KEY", "pk_from_env")
    assert find_credentials(url).source == "PERSONA_API_KEY"
    # Without a URL, the stored one is the default.
    monkeypatch.delenv("PERSONA_API_KEY")
    assert Client().base_url == url and Client().api_key == "pk_from_login"


def test_a_401_says_where_keys_were_looked_for(clean_env: Path) -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(401, json={"error": "unauthorized", "detail": "missing API key"})

    client = Client("http://test", transport=httpx.MockTransport(handler))
    with pytest.raises(AuthenticationError) as missing:
        client.list_drivers()
    assert str(config_path()) in str(missing.value) and "persona login" in str(missing.value)
    assert missing.value.status_code == 401


def test_unreachable_says_how_to_start_the_service() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("refused", request=request)

    client = Client("http://test", api_key="k", transport=httpx.MockTransport(handler))
    with pytest.raises(TransportError, match="not reachable at http://test.*persona serve"):
        client.controllers()


def _job(status: str, progress: float) -> dict[str, Any]:
    return {
        "id": "job_0123456789abcdef",
        "kind": "train",
        "status": status,
        "driver_id": None,
        "progress": progress,
        "phase": "fit",
        "iteration": 0,
        "loss": None,
        "attempts": 1,
        "max_attempts": 3,
        "cancel_requested": False,
        "error": None,
        "request": {},
        "result": {},
        "worker": None,
        "links": {},
        "created_at": "2027-01-01T00:00:00Z",
        "started_at": None,
        "finished_at": None,
        "heartbeat_at": None,
        "lease_expires_at": None,
    }


STATES = [("queued", 0.0), ("running", 0.5), ("succeeded", 1.0)]


def _jobs_transport() -> httpx.MockTransport:
    answers = iter(STATES)

    def handler(request: httpx.Request) -> httpx.Response:
        assert request.url.path == "/v1/jobs/job_0123456789abcdef"
        return httpx.Response(200, json=_job(*next(answers)))

    return httpx.MockTransport(handler)


def test_wait_for_reports_progress() -> None:
    seen: list[float] = []
    client = Client("http://test", api_key="k", transport=_jobs_transport())
    done = client.wait_for(
        {"id": "job_0123456789abcdef"}, progress=lambda j: seen.append(j.progress), poll=0
    )
    assert isinstance(done, JobPublic) and done.status == "succeeded"
    assert seen == [0.0, 0.5, 1.0]


def test_async_wait_for_takes_an_async_callback() -> None:
    seen: list[str] = []

    async def note(job: JobPublic) -> None:
        seen.append(job.status)

    async def scenario() -> JobPublic:
        async with AsyncClient("http://test", api_key="k", transport=_jobs_transport()) as c:
            return await c.wait_for("job_0123456789abcdef", progress=note, poll=0)

    assert asyncio.run(scenario()).status == "succeeded"
    assert seen == ["queued", "running", "succeeded"]


def test_typed_methods_against_the_app(app_client) -> None:  # type: ignore[no-untyped-def]
    client = Client("http://test", api_key=ADMIN_KEY, transport=AppTransport(app_client))
    alice = client.create_driver("alice")
    with pytest.raises(ConflictError) as taken:
        client.create_driver("alice")
    assert alice.id in str(taken.value.detail)
    body = idm_follower(100).to_csv(index=False).encode()
    first = client.upload_demonstration(alice.id, body, format="csv")
    assert client.upload_demonstration(alice.id, body, format="csv").id == first.id
    imported = client.import_demonstrations(EXAMPLE_CSV)
    assert (imported.count, imported.new) == (4, 4)
    assert client.import_demonstrations(EXAMPLE_CSV).new == 0
    assert client.controllers().count == 0
    assert client.list_runs().count == 0
    with pytest.raises(NotFoundError):
        client.controller("ctl_0123456789abcdef")
    with pytest.raises(NotFoundError):
        client.create_evaluation(["ctl_0123456789abcdef"], [first.id], closed_loop="numpy")
    with pytest.raises(NotFoundError):
        client.list_artifacts("job_0123456789abcdef")
    with pytest.raises(NotFoundError):
        client.download_artifact("art_0123456789abcdef")
    job = client.submit_job(
        {"kind": "train", "driver_id": alice.id, "demonstration_ids": [first.id]}
    )
    assert client.job(job.id).status == "queued"
    assert [j.id for j in client.jobs(kind="train").data] == [job.id]


def test_a_run_needs_a_known_controller(app_client) -> None:  # type: ignore[no-untyped-def]
    client = Client("http://test", api_key=ADMIN_KEY, transport=AppTransport(app_client))
    with pytest.raises(NotFoundError):
        client.create_run("ring_road", ["ctl_0123456789abcdef"], duration_s=5, count=1)
    assert json.loads(json.dumps(client.list_runs().model_dump(mode="json")))["count"] == 0
