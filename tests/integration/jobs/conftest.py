from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.integration.jobs.harness import Service, free_port, wait_until

RAY = shutil.which("ray") or str(Path(os.sys.executable).with_name("ray"))


@pytest.fixture(scope="session")
def ray_address(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """PERSONA_TEST_RAY_ADDRESS, or a local Ray head started (and stopped) here.

    The head runs with ``--block`` in its own process group, so stopping it ends exactly
    the processes it started (``ray stop --force`` would end every Ray on the machine)."""
    address = os.environ.get("PERSONA_TEST_RAY_ADDRESS")
    if address:
        yield address
        return
    port = free_port()
    log = (tmp_path_factory.mktemp("ray") / "head.log").open("wb")
    # Ray >= 2.61 refuses a head (and clients) without an authentication token, and 2.59-2.60
    # turn it on at the head but not in clients: token mode, said explicitly, works for all.
    # The services and Ray clients the tests start inherit both from here.
    auth_before = {k: os.environ.get(k) for k in ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN")}
    os.environ["RAY_AUTH_MODE"] = "token"
    os.environ["RAY_AUTH_TOKEN"] = auth_before["RAY_AUTH_TOKEN"] or secrets.token_hex(32)
    head = subprocess.Popen(
        [
            RAY,
            "start",
            "--head",
            "--block",
            "--node-ip-address=127.0.0.1",
            f"--port={port}",
            "--num-cpus=2",
            "--include-dashboard=false",
            "--disable-usage-stats",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    address = f"127.0.0.1:{port}"

    def up() -> bool:
        if head.poll() is not None:
            raise RuntimeError("ray start --head exited early")
        probe = subprocess.run(
            [RAY, "status", f"--address={address}"], capture_output=True, timeout=60
        )
        return probe.returncode == 0

    try:
        wait_until(up, 120, every=1.0)
        yield address
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(timeout=10)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(head.pid, signal.SIGKILL)
            head.wait(timeout=10)
        for key, value in auth_before.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


@pytest.fixture(params=["local", pytest.param("ray", marks=pytest.mark.ray)])
def executor(request: pytest.FixtureRequest) -> str:
    return str(request.param)


ServiceFactory = Callable[..., Service]


@pytest.fixture
def make_service(
    tmp_path: Path, executor: str, request: pytest.FixtureRequest
) -> Iterator[ServiceFactory]:
    """Start services on a fresh data directory (the same one for restarts)."""
    started: list[Service] = []
    env: dict[str, str] = {"PERSONA_EXECUTOR": executor}
    if executor == "ray":
        env["PERSONA_RAY_ADDRESS"] = request.getfixturevalue("ray_address")

    def make(**overrides: str) -> Service:
        service = Service(tmp_path / "data", **{**env, **overrides}).start()
        started.append(service)
        return service

    yield make
    for service in started:
        service.stop()


@pytest.fixture
def api_only(tmp_path: Path) -> Iterator[Service]:
    """A service that queues but never runs jobs (PERSONA_EXECUTOR=none): deterministic
    checks of validation, idempotency and quotas."""
    service = Service(
        tmp_path / "api-only",
        PERSONA_EXECUTOR="none",
        PERSONA_MAX_QUEUED_JOBS_PER_ACCOUNT="3",
    ).start()
    yield service
    service.stop()
