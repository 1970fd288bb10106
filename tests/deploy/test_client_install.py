"""``pip install ./clients`` in a fresh virtual environment: the client installs alone.

A real install from the package index (with the ``stream`` extra, the largest client), then
the installed set is read: none of the service's heavy dependencies may be in it, and the
client and its wire models import there without the service.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.slow]

# What the service needs and a client must not pull in (distribution names, normalised).
SERVICE_ONLY = {
    "torch",
    "eclipse-sumo",
    "libsumo",
    "traci",
    "sumolib",
    "fastapi",
    "starlette",
    "uvicorn",
    "sqlalchemy",
    "alembic",
    "persona-driving",
}


def _normalised(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def test_client_installs_without_the_service(tmp_path: Path) -> None:
    # A copy: the build must not depend on (or write into) the rest of the checkout.
    source = tmp_path / "clients"
    shutil.copytree(ROOT / "clients", source, ignore=shutil.ignore_patterns("__pycache__"))
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    python = str(env_dir / "bin" / "python")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}

    def run(*args: str) -> str:
        result = subprocess.run(
            [python, *args], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900
        )
        assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
        return result.stdout

    run("-m", "pip", "install", "-q", f"{source}[stream]")
    listing = json.loads(run("-m", "pip", "list", "--format", "json"))
    installed = {_normalised(d["name"]) for d in listing}
    assert {"persona-client", "httpx", "pydantic", "websockets", "httpx-ws"} <= installed
    assert installed & SERVICE_ONLY == set()
    probe = (
        "from persona_client import Client, models; "
        "print(models.RunRequest(scenario='ring_road', controller_ids=['c'], count=1, "
        "duration_s=1).kind)"
    )
    assert run("-c", probe).strip() == "run"
    no_service = "import importlib.util as u, sys; sys.exit(u.find_spec('service') is not None)"
    run("-c", no_service)
