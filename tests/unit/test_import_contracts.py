"""The architecture's import rules (``[tool.importlinter]`` in pyproject.toml), checked."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import service

ROOT = Path(__file__).resolve().parents[2]


def lint_imports() -> str:
    found = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    if found is None:
        pytest.skip("import-linter is not installed (pip install -e '.[dev]')")
    return found


def test_import_contracts_hold() -> None:
    # This checkout's packages, not an installed copy of them.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "clients")])}
    result = subprocess.run(
        [lint_imports(), "--no-cache"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stdout[-6000:] + result.stderr[-2000:]
    assert "broken" not in result.stdout.split("Contracts:")[-1].split(",")[0]


def test_irl_contract_names_every_other_part_of_the_service() -> None:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (contract,) = [c for c in config["contracts"] if c["id"] == "irl-alone"]
    package = Path(service.__file__).parent
    parts = {
        f"service.{p.stem}"
        for p in package.iterdir()
        if (p.suffix == ".py" and p.stem != "__init__") or (p / "__init__.py").exists()
    }
    assert set(contract["forbidden_modules"]) == parts - {"service.irl"}


def test_client_contract_forbids_all_of_the_service() -> None:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    assert {"service", "persona_client"} <= set(config["root_packages"])
    (contract,) = [c for c in config["contracts"] if c["id"] == "client-alone"]
    assert contract["source_modules"] == ["persona_client"]
    assert contract["forbidden_modules"] == ["service"]
    (cycles,) = [c for c in config["contracts"] if c["id"] == "no-cycles"]
    assert {"service", "persona_client"} <= set(cycles["ancestors"])


def test_the_runtime_contracts_name_every_other_part_of_the_client() -> None:
    # The controller runtime installs with numpy alone, and the learning library may use of
    # the client only the runtime: a new module of the client must be named in both lists.
    import persona_client

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    package = Path(persona_client.__file__).parent
    parts = {
        f"persona_client.{p.stem}"
        for p in package.iterdir()
        if (p.suffix == ".py" and p.stem != "__init__") or (p / "__init__.py").exists()
    }
    for contract_id, source in (
        ("runtime-alone", "persona_client.runtime"),
        ("irl-client-runtime", "service.irl"),
    ):
        (contract,) = [c for c in config["contracts"] if c["id"] == contract_id]
        assert contract["source_modules"] == [source]
        assert set(contract["forbidden_modules"]) == parts - {"persona_client.runtime"}
