"""``pip install ./clients`` in a fresh virtual environment: the client installs alone.

A real install from the package index (with the ``stream`` and ``sumo`` extras), then the
installed set is read: none of the service's heavy dependencies may be in it, and the client
and its wire models import there without the service. There too, ``drive()`` drives vehicles
with controllers the server's code made, one of them downloaded from a running service, and
they act exactly as the server's own code makes them act.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import venv
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from service.irl import Controller, fit, make_config
from tests.conftest import start_service
from tests.unit.irl.conftest import make_episode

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


PROBE = Path(__file__).with_name("drive_probe.py")
# gap [m], speed [m/s], leader speed [m/s], previous accel [m/s²]; NaN: no leader.
STATES = [[30.0, 12.0, 12.5, 0.0], [8.0, 10.0, 6.0, -1.0], [float("nan"), 20.0, float("nan"), 0.5]]
Run = Callable[..., str]


@pytest.fixture(scope="module")
def client_python(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Run, Path]]:
    """A fresh virtual environment with the client alone (``[stream,sumo]``) installed."""
    tmp_path = tmp_path_factory.mktemp("client-install")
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

    run("-m", "pip", "install", "-q", f"{source}[stream,sumo]")
    yield run, tmp_path


def test_client_installs_without_the_service(client_python: tuple[Run, Path]) -> None:
    run, _ = client_python
    listing = json.loads(run("-m", "pip", "list", "--format", "json"))
    installed = {_normalised(d["name"]) for d in listing}
    assert {"persona-client", "httpx", "pydantic", "websockets", "httpx-ws", "numpy"} <= installed
    assert installed & SERVICE_ONLY == set()
    probe = (
        "from persona_client import Client, models; "
        "print(models.RunRequest(scenario='ring_road', controller_ids=['c'], count=1, "
        "duration_s=1).kind)"
    )
    assert run("-c", probe).strip() == "run"
    no_service = "import importlib.util as u, sys; sys.exit(u.find_spec('service') is not None)"
    run("-c", no_service)


def _server_side(path: Path) -> dict[str, Any]:
    """What the probe reports for the artifact at ``path``, run with the checkout's code (the
    service importable), its policy checked against the server's Controller."""
    found = subprocess.run(
        [sys.executable, str(PROBE), json.dumps(STATES), str(path)],
        env={**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "clients")])},
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    (answer,) = json.loads(found.stdout).values()
    states = np.array(STATES)
    controller = Controller.load(path)
    expected = controller.act_batch(states[:, 0], states[:, 1], states[:, 2], states[:, 3])
    np.testing.assert_allclose(answer["act_batch"], expected, rtol=1e-12, atol=1e-12)
    return dict(answer)


def _check_driven(in_client: dict[str, Any], on_server: dict[str, Any]) -> None:
    """The client-only install drove exactly as the server's code does, without collision."""
    assert in_client["act_batch"] == pytest.approx(on_server["act_batch"], rel=1e-12, abs=1e-12)
    for vid, accels in in_client["accels"].items():
        np.testing.assert_allclose(accels, on_server["accels"][vid], rtol=1e-9, atol=1e-9)
        assert sum(np.isfinite(accels)) > 200  # the controller drove most steps
    assert in_client["interventions"] == on_server["interventions"]
    assert in_client["min_gap"] > 0.5


def test_drive_runs_server_made_controllers_with_the_client_alone(
    client_python: tuple[Run, Path],
) -> None:
    run, tmp_path = client_python
    small_gbirl = make_config(
        "gbirl", {"n_patterns": 300, "restarts": 2, "refine": 1, "outer_steps": 2}
    )
    idm = fit("idm_default", [], make_config("idm_default", {})).controller
    idm.meta["reaction_delay_s"] = 0.5  # through the delay line too
    controllers = {
        "gbirl": fit("gbirl", [make_episode(seconds=60, seed=2)], small_gbirl).controller,
        "idm_delay": Controller.from_bytes(idm.to_bytes()),
    }
    paths = {}
    for name, controller in controllers.items():
        paths[name] = tmp_path / f"{name}.npz"
        paths[name].write_bytes(controller.to_bytes())
    in_client = json.loads(run(str(PROBE), json.dumps(STATES), *map(str, paths.values())))
    for path in paths.values():
        _check_driven(in_client[str(path)], _server_side(path))
    assert in_client[str(paths["idm_delay"])]["reaction_delay_s"] == 0.5


@pytest.mark.sumo
def test_a_controller_downloaded_with_the_client_drives_in_the_runtime(
    client_python: tuple[Run, Path],
) -> None:
    run, tmp_path = client_python
    running = start_service(
        tmp_path / "data", env={"PERSONA_EXECUTOR": "local", "PERSONA_WORKERS": "1"}
    )
    try:
        client = running.client()
        driver = client.create_driver("deployed")
        demo = client.record_persona(driver.id, duration_s=30, seed=1)
        job = client.train(driver.id, [demo.id], algorithm="idm_default")
        assert client.wait_job(job.id, timeout=600)["status"] == "succeeded"
        (listed,) = client.list_controllers(driver.id)["data"]
        downloaded = client.download_controller(listed["id"])
        answer = run(
            str(PROBE), json.dumps(STATES), "--download", running.url, running.admin_key,
            listed["id"],
        )  # fmt: skip
    finally:
        running.stop()
    path = tmp_path / "downloaded.npz"
    path.write_bytes(downloaded)
    _check_driven(json.loads(answer)[listed["id"]], _server_side(path))
