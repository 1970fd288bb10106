"""``persona serve`` on loopback for the length of a ``with`` block (benchmarks)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

BENCH_KEY = "pk_bench_admin"


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class LocalService:
    """``persona serve`` on loopback for the length of a ``with`` block."""

    def __init__(self, data_dir: Path, env: dict[str, str] | None = None) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = {
            **os.environ,
            "PERSONA_DATA_DIR": str(data_dir),
            "PERSONA_PORT": str(self.port),
            "PERSONA_HOST": "127.0.0.1",
            "PERSONA_ADMIN_KEY": BENCH_KEY,
            "PERSONA_EXECUTOR": "none",
            **(env or {}),
        }
        self.log = data_dir / "service.log"
        data_dir.mkdir(parents=True, exist_ok=True)

    def __enter__(self) -> LocalService:
        import httpx

        self.process = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "serve"],
            env=self.env,
            stdout=self.log.open("ab"),
            stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"service exited: {self.log.read_text()[-2000:]}")
            try:
                if httpx.get(f"{self.url}/v1/health", timeout=2).status_code == 200:
                    return self
            except httpx.TransportError:
                time.sleep(0.2)
        raise RuntimeError("service did not start within 60 s")

    def __exit__(self, *_: object) -> None:
        self.process.terminate()
        try:
            self.process.wait(20)
        except subprocess.TimeoutExpired:
            self.process.kill()

    def client(self) -> Any:
        from persona_client import Client

        return Client(self.url, api_key=BENCH_KEY)
