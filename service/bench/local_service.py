"""A real Persona service on loopback in a subprocess: the one launcher the benchmarks and
the test suites share.

A subprocess, not a thread: callers kill it (SIGKILL), restart it on the same data
directory and kill its job processes, exactly as production would see it.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any, Literal

BENCH_KEY = "pk_bench_admin"

# "cli" starts the service as a user does (``persona serve``); "uvicorn" starts the app
# factory directly with warnings-only logging, for suites that read the log for errors.
Launcher = Literal["cli", "uvicorn"]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


class LoopbackService:
    """``persona serve`` on 127.0.0.1 with its own data directory.

    ``env`` overrides the service's environment; ``admin_key=None`` starts it without an
    admin key (and removes one inherited from the caller's environment).
    """

    def __init__(
        self,
        data_dir: Path,
        env: dict[str, str] | None = None,
        *,
        admin_key: str | None = BENCH_KEY,
        port: int | None = None,
        launcher: Launcher = "cli",
        log_name: str | None = None,
    ) -> None:
        self.data_dir = data_dir
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.admin_key = admin_key or ""
        self.launcher = launcher
        self.env = {
            **os.environ,
            "PERSONA_DATA_DIR": str(data_dir),
            "PERSONA_PORT": str(self.port),
            "PERSONA_HOST": "127.0.0.1",
            **(env or {}),
        }
        if admin_key:
            self.env["PERSONA_ADMIN_KEY"] = admin_key
        else:
            self.env.pop("PERSONA_ADMIN_KEY", None)
        self.log_path = data_dir / (log_name or f"service-{self.port}.log")
        self.process: subprocess.Popen[bytes] | None = None
        self._log_handle: IO[bytes] | None = None

    def _command(self) -> list[str]:
        if self.launcher == "cli":
            return [sys.executable, "-m", "service.cli", "serve"]
        return [
            sys.executable,
            "-m",
            "uvicorn",
            "service.app:create_app",
            "--factory",
            "--host",
            "127.0.0.1",
            "--port",
            str(self.port),
            "--log-level",
            "warning",
        ]

    def start(self, timeout: float = 60) -> LoopbackService:
        """Start the process and return once ``/v1/health`` answers 200."""
        import httpx

        self.data_dir.mkdir(parents=True, exist_ok=True)
        self._log_handle = self.log_path.open("ab")
        process = subprocess.Popen(
            self._command(), env=self.env, stdout=self._log_handle, stderr=subprocess.STDOUT
        )
        self.process = process
        deadline = time.monotonic() + timeout
        try:
            while time.monotonic() < deadline:
                if process.poll() is not None:
                    raise RuntimeError(f"service exited early; log:\n{self.log_text()}")
                try:
                    if httpx.get(f"{self.url}/v1/health", timeout=2).status_code == 200:
                        return self
                except httpx.HTTPError:
                    pass
                time.sleep(0.2)
            raise RuntimeError(
                f"service did not become healthy in {timeout} s; log:\n{self.log_text()}"
            )
        except BaseException:
            # a ``with`` block whose start fails (or is interrupted: Ctrl-C, SIGTERM as
            # SystemExit) never reaches its exit, so the process is stopped here
            self.stop(signal.SIGKILL)
            raise

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 20) -> None:
        """Send ``sig`` (SIGKILL: no shutdown hook runs) and wait; kill after ``timeout`` s."""
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=10)
        if self._log_handle is not None:
            self._log_handle.close()
            self._log_handle = None

    def log_text(self, chars: int = 8000) -> str:
        """The end of the service's log."""
        try:
            return self.log_path.read_text(errors="replace")[-chars:]
        except FileNotFoundError:
            return ""

    def api_client(self, api_key: str | None = None, **options: Any) -> Any:
        """A ``persona_client.Client`` with ``api_key`` (the admin key by default)."""
        from persona_client import Client

        return Client(self.url, api_key=api_key or self.admin_key, **options)

    def http_client(self, api_key: str | None = None, timeout: float = 30) -> Any:
        """An ``httpx.Client`` on the service's URL, authorised with ``api_key``."""
        import httpx

        key = api_key or self.admin_key
        return httpx.Client(
            base_url=self.url, headers={"Authorization": f"Bearer {key}"}, timeout=timeout
        )

    def __enter__(self) -> LoopbackService:
        return self.start()

    def __exit__(self, *_: object) -> None:
        self.stop()


class LocalService(LoopbackService):
    """The benchmarks' service: no job executor, admin key :data:`BENCH_KEY`, log in
    ``service.log``; used as a ``with`` block."""

    def __init__(self, data_dir: Path, env: dict[str, str] | None = None) -> None:
        super().__init__(
            data_dir, {"PERSONA_EXECUTOR": "none", **(env or {})}, log_name="service.log"
        )

    @property
    def log(self) -> Path:
        return self.log_path

    def __enter__(self) -> LocalService:
        self.start()
        return self

    def client(self) -> Any:
        return self.api_client()
