"""The Dockerfile and compose file agree with the README, the settings and the CLI.

No Docker engine is needed: both files are parsed and checked against the code.
"""

from __future__ import annotations

import re
import shlex
import tomllib
from pathlib import Path

import pytest
import yaml
from dockerfile_parse import DockerfileParser

from service.cli import app as cli_app
from service.config import Settings

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def dockerfile() -> DockerfileParser:
    parser = DockerfileParser(path=str(ROOT / "Dockerfile"))
    return parser


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def instructions(parser: DockerfileParser, name: str) -> list[str]:
    return [i["value"] for i in parser.structure if i["instruction"] == name]


def cli_commands() -> set[str]:
    return {c.name or c.callback.__name__ for c in cli_app.registered_commands}


def settings_env_names() -> set[str]:
    return {f"PERSONA_{name.upper()}" for name in Settings.model_fields}


def pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_dockerfile_installs_the_project_like_the_readme(dockerfile) -> None:  # type: ignore[no-untyped-def]
    runs = instructions(dockerfile, "RUN")
    project = pyproject()["project"]
    torch_pin = next(d for d in project["dependencies"] if d.startswith("torch"))
    assert any(torch_pin in run and "whl/cpu" in run for run in runs), "CPU torch, same pin"
    installs = [r for r in runs if re.search(r"pip install \"?\.(\[|\"|$)", r)]
    assert len(installs) == 1
    extras = re.search(r"\.\[([a-z,]+)\]", installs[0]).group(1).split(",")
    assert set(extras) <= set(project["optional-dependencies"])
    readme = (ROOT / "README.md").read_text()
    assert "pip install -e ." in readme.split("## Quick start", 1)[1].split("```")[1]
    assert dockerfile.baseimage.startswith("python:3.11") and "slim" in dockerfile.baseimage


def test_dockerfile_runtime_matches_settings(dockerfile) -> None:  # type: ignore[no-untyped-def]
    env = dockerfile.envs
    assert set(k for k in env if k.startswith("PERSONA_")) <= settings_env_names()
    assert instructions(dockerfile, "USER") == ["persona"], "runs as a non-root user"
    assert instructions(dockerfile, "EXPOSE") == [env["PERSONA_PORT"]]
    assert env["PERSONA_HOST"] == "0.0.0.0"
    volumes = instructions(dockerfile, "VOLUME")
    assert env["PERSONA_DATA_DIR"] in volumes[0]
    entry = shlex.split(instructions(dockerfile, "ENTRYPOINT")[0].strip("[]").replace(",", " "))
    cmd = shlex.split(instructions(dockerfile, "CMD")[0].strip("[]").replace(",", " "))
    assert entry == ["persona"] and cmd == ["serve"]
    assert "serve" in cli_commands()
    assert pyproject()["project"]["scripts"]["persona"] == "service.cli:main"
    health = instructions(dockerfile, "HEALTHCHECK")[0]
    assert "/v1/health" in health and "PERSONA_PORT" in health


def test_compose_wires_services_by_environment(compose) -> None:  # type: ignore[no-untyped-def]
    services = compose["services"]
    assert {"api", "worker", "postgres", "ray-head", "ray-worker"} <= set(services)
    known = settings_env_names()
    commands = cli_commands()
    pg = services["postgres"]["environment"]
    head_port = next(
        a.split("=")[1] for a in services["ray-head"]["command"] if a.startswith("--port=")
    )
    for name in ("api", "worker", "ray-head", "ray-worker"):
        service = services[name]
        env = service["environment"]
        assert {k for k in env if k.startswith("PERSONA_")} <= known, name
        url = env["PERSONA_DATABASE_URL"]
        assert url.startswith("postgresql+psycopg://")
        assert (
            f"{pg['POSTGRES_USER']}:{pg['POSTGRES_PASSWORD']}@postgres:5432/{pg['POSTGRES_DB']}"
            in url
        )
        mounts = {v.split(":")[1] for v in service["volumes"]}
        assert env["PERSONA_DATA_DIR"] in mounts, f"{name} must share the blobs volume"
    for name in ("worker", "ray-head", "ray-worker"):  # Ray >= 2.61: one token for all of them
        assert services[name]["environment"]["RAY_AUTH_TOKEN"].startswith("${RAY_AUTH_TOKEN:?")
        assert services[name]["environment"]["RAY_AUTH_MODE"] == "token"
    assert services["api"]["command"] == ["serve"] and services["worker"]["command"] == ["worker"]
    assert {"serve", "worker"} <= commands
    assert services["api"]["environment"]["PERSONA_EXECUTOR"] == "none"
    worker = services["worker"]["environment"]
    assert worker["PERSONA_EXECUTOR"] == "ray"
    assert worker["PERSONA_RAY_ADDRESS"] == f"ray-head:{head_port}"
    port = services["api"]["environment"]["PERSONA_PORT"]
    assert f"{port}:{port}" in services["api"]["ports"]
    for name, service in services.items():
        if name != "postgres":
            assert service["build"] == "." and service["image"] == "persona:latest"
    # The settings accept what compose sets.
    Settings(
        **{
            k.removeprefix("PERSONA_").lower(): v
            for k, v in worker.items()
            if k.startswith("PERSONA_") and k != "PERSONA_ADMIN_KEY"
        }
        | {"data_dir": "/tmp"}
    )


def test_readme_explains_the_three_ways_to_run() -> None:
    readme = (ROOT / "README.md").read_text()
    assert "persona serve" in readme
    assert "docker compose up" in readme
    assert "PERSONA_EXECUTOR=ray" in readme and "PERSONA_RAY_ADDRESS" in readme
