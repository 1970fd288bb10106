"""Run what the Dockerfile runs, in a fresh virtual environment, then start the
service the way its entry point does and run its health check.

This is what a ``docker build`` and ``docker run`` would do, minus the engine
(none runs on CI machines). The torch line uses PyTorch's CPU index in the image;
here the same pin resolves to the CPU wheel the package index serves this machine.
"""

from __future__ import annotations

import os
import shlex
import socket
import subprocess
import venv
from pathlib import Path

import pytest
from dockerfile_parse import DockerfileParser

from tests.support import wait_until

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.slow]


def enabled() -> bool:
    return bool(
        os.environ.get("PERSONA_TEST_DOCKER_COMMANDS") or os.environ.get("PERSONA_TEST_REQUIRE_ALL")
    )


@pytest.mark.skipif(
    not enabled(), reason="set PERSONA_TEST_DOCKER_COMMANDS=1 (minutes: a fresh install)"
)
def test_dockerfile_commands_build_a_service_that_is_healthy(tmp_path: Path) -> None:
    parser = DockerfileParser(path=str(ROOT / "Dockerfile"))
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    bin_dir = env_dir / "bin"
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "VIRTUAL_ENV": str(env_dir)}
    env.pop("PYTHONPATH", None)
    for instruction in parser.structure:
        if instruction["instruction"] != "RUN" or "pip install" not in instruction["value"]:
            continue
        command = instruction["value"]
        if "--index-url" in command:
            args = shlex.split(command)
            command = " ".join(
                a for i, a in enumerate(args) if a != "--index-url" and args[i - 1] != "--index-url"
            )
        subprocess.run(
            command,
            shell=True,
            cwd=ROOT,
            env=env,
            check=True,
            timeout=1800,
            stdout=subprocess.DEVNULL,
        )
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    run_env = {
        **env,
        **parser.envs,
        "PERSONA_DATA_DIR": str(tmp_path / "data"),
        "PERSONA_HOST": "127.0.0.1",
        "PERSONA_PORT": str(port),
    }
    entry = parser.structure
    entrypoint = next(i["value"] for i in entry if i["instruction"] == "ENTRYPOINT")
    cmd = next(i["value"] for i in entry if i["instruction"] == "CMD")
    argv = [a.strip(' "') for a in (entrypoint.strip("[]") + "," + cmd.strip("[]")).split(",")]
    argv[0] = str(bin_dir / argv[0])
    process = subprocess.Popen(
        argv, cwd=tmp_path, env=run_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    health = next(i["value"] for i in entry if i["instruction"] == "HEALTHCHECK")
    check = [a.strip(' "') for a in health.split("CMD", 1)[1].strip().strip("[]").split('", "')]
    check[0] = str(bin_dir / "python")
    try:

        def healthy() -> bool:
            assert process.poll() is None, process.stdout.read().decode()[-3000:]
            return subprocess.run(check, env=run_env, capture_output=True).returncode == 0

        try:
            wait_until(healthy, 90, every=1.0)
        except TimeoutError:
            pytest.fail("the health check never passed")
        assert (tmp_path / "data" / "admin.key").exists()
    finally:
        process.terminate()
        process.wait(30)
