"""The ``persona`` command against a real service on loopback (typer's CliRunner).

One service per module, with the local job executor, so that ``train``, ``evaluate`` and
``run`` with ``--wait`` go through real job processes. Every invocation gets an empty user
config directory and no key in the environment unless the test gives one.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from typer.testing import CliRunner

from service.cli import app
from tests.integration.jobs.harness import ADMIN_KEY, Service

EXAMPLE_CSV = Path(__file__).resolve().parents[2] / "examples" / "cars.csv"


@dataclass
class Invocation:
    exit_code: int
    stdout: str
    stderr: str

    @property
    def lines(self) -> list[str]:
        return [line for line in self.stderr.splitlines() if line.strip()]


@dataclass
class Cli:
    url: str
    home: Path  # XDG_CONFIG_HOME and the working directory's stand-in
    key: str | None = ADMIN_KEY

    def __call__(self, *args: str, key: str | None = "default", **env: str) -> Invocation:
        key = self.key if key == "default" else key
        environment = {
            "PERSONA_URL": self.url,
            "PERSONA_API_KEY": key or "",
            "PERSONA_ADMIN_KEY": "",
            "PERSONA_DATA_DIR": str(self.home / "no-data-dir"),
            "XDG_CONFIG_HOME": str(self.home / "config"),
            "COLUMNS": "80",
            **env,
        }
        result = CliRunner().invoke(app, list(args), env=environment, catch_exceptions=True)
        if result.exception is not None and not isinstance(result.exception, SystemExit):
            raise result.exception
        return Invocation(result.exit_code, result.stdout, result.stderr)


@pytest.fixture(scope="module")
def persona_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    service = Service(tmp_path_factory.mktemp("cli-service"), PERSONA_WORKERS="1").start()
    try:
        yield service
    finally:
        service.stop()


@pytest.fixture
def cli(persona_service: Service, tmp_path: Path) -> Cli:
    return Cli(persona_service.url, tmp_path)


def account_key(cli: Cli, name: str) -> str:
    """A fresh account (so each test starts without drivers) and its key."""
    import json

    made = cli("accounts", "create", name, "--json")
    assert made.exit_code == 0, made.stderr
    return str(json.loads(made.stdout)["api_key"])


def assert_one_line_error(result: Invocation, *needles: str) -> None:
    """Failed with exit code 1, one line on stderr, no traceback, saying each needle."""
    assert result.exit_code == 1, (result.exit_code, result.stdout, result.stderr)
    assert "Traceback" not in result.stderr + result.stdout
    assert len(result.lines) == 1, result.stderr
    assert result.lines[0].startswith("error: "), result.stderr
    for needle in needles:
        assert needle in result.lines[0], (needle, result.lines[0])
