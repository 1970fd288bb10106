"""A benchmark stopped by SIGTERM stops the loopback service it started, too."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import pytest

pytestmark = [pytest.mark.sumo, pytest.mark.slow]
REPO = Path(__file__).resolve().parents[2]


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (Linux /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _listening_port(pid: int) -> int | None:
    """The TCP port ``pid`` listens on (its socket inodes against /proc/net/tcp), if any."""
    inodes = set()
    for fd in (Path("/proc") / str(pid) / "fd").glob("*"):
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        cols = line.split()
        if cols[3] == "0A" and cols[9] in inodes:  # 0A: LISTEN
            return int(cols[1].split(":")[1], 16)
    return None


def _healthy(pid: int) -> bool:
    port = _listening_port(pid)
    if port is None:
        return False
    try:
        return httpx.get(f"http://127.0.0.1:{port}/v1/health", timeout=2).status_code == 200
    except httpx.HTTPError:
        return False


def _wait(condition: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return False


def _serve_children(pid: int) -> list[int]:
    return [
        c
        for c in _children(pid)
        if _alive(c)
        and b"service.cli\x00serve" in (Path("/proc") / str(c) / "cmdline").read_bytes()
    ]


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="reads /proc")
@pytest.mark.parametrize("when", ["starting", "running"])
def test_sigterm_stops_the_benchmarks_loopback_service(tmp_path: Path, when: str) -> None:
    env = {**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{REPO / 'clients'}"}
    bench = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "bench", "sim", "--steps", "20000", "--json"],
        cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        assert _wait(lambda: bool(_serve_children(bench.pid)), 90), "no service started"
        (service,) = _serve_children(bench.pid)
        if when == "running":  # inside the benchmark's ``with`` block
            assert _wait(lambda: _healthy(service), 90), "the service never became healthy"
        bench.send_signal(signal.SIGTERM)
        assert bench.wait(timeout=60) == 128 + signal.SIGTERM
        # the service was the benchmark's child; now an orphan unless the benchmark stopped it
        assert _wait(lambda: not _alive(service), 30), "the loopback service outlived its bench"
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.wait(10)
