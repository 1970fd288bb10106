"""``persona population train|list|show|delete`` and ``persona train --population`` against a
real service with its job worker."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.cli.conftest import Cli, account_key, assert_one_line_error
from tests.conftest import idm_follower

# (T, a) of five synthetic IDM drivers.
STYLES = [(0.9, 1.6), (1.2, 1.3), (1.5, 1.0), (1.8, 0.9), (2.1, 0.8)]


def _drivers_with_demonstrations(cli: Cli, tmp_path: Path, count: int) -> list[str]:
    names = []
    for i, (T, a) in enumerate(STYLES[:count]):
        name = f"style{i}"
        assert cli("drivers", "create", name).exit_code == 0
        path = tmp_path / f"{name}.csv"
        idm_follower(300, T=T, a=a, seed=i).to_csv(path, index=False)
        uploaded = cli("demos", "upload", name, str(path))
        assert uploaded.exit_code == 0, uploaded.stderr
        names.append(name)
    return names


def test_too_few_drivers_is_one_clear_line(cli: Cli, tmp_path: Path) -> None:
    cli.key = account_key(cli, "cli-population-few")
    names = _drivers_with_demonstrations(cli, tmp_path, 2)
    listed = cli("population", "list", "--json")
    assert listed.exit_code == 0 and not [
        p for p in json.loads(listed.stdout)["data"] if not p["read_only"]
    ]
    assert_one_line_error(
        cli("population", "train", "--driver", names[0], "--driver", names[1]),
        "at least 5 drivers",
        "found 2",
    )
    assert_one_line_error(cli("population", "train", "--driver", "nobody"), "no driver named")
    assert_one_line_error(cli("population", "show", "pop_0123456789abcdef"), "not found")


@pytest.mark.slow
def test_train_list_show_use_and_delete(cli: Cli, tmp_path: Path) -> None:
    cli.key = account_key(cli, "cli-population")
    names = _drivers_with_demonstrations(cli, tmp_path, 5)
    trained = cli("population", "train", "--name", "five styles", "--wait")
    assert trained.exit_code == 0, trained.stderr
    assert "(5 drivers, 10 samples)" in trained.stdout  # a prefix and the whole, each
    population_id = trained.stdout.split()[1]
    assert population_id.startswith("pop_")

    listed = cli("population", "list")
    assert population_id in listed.stdout and "five styles" in listed.stdout
    shown = json.loads(cli("population", "show", population_id[:8], "--json").stdout)
    assert shown["id"] == population_id and shown["drivers"] == 5
    table = cli("population", "show", population_id)
    assert "centre" in table.stdout and "five styles" in table.stdout
    # the check's choices in words: per length of data where it has rows, then for the rest
    rows = shown["meta"]["pooled"]["by_length"]
    assert ("with up to 17 s of data: " in table.stdout) == bool(rows)
    assert "as the intent's prior" in table.stdout
    for parameter in ("v0", "T", "s0", "a", "b"):
        assert f" {parameter} " in table.stdout

    demo = json.loads(cli("demos", "list", "--driver", names[0], "--json").stdout)["data"][0]
    assert_one_line_error(
        cli(
            "train",
            names[0],
            "--demo",
            demo["id"],
            "--algorithm",
            "idm",
            "--population",
            population_id,
        ),
        "needs algorithm gbirl",
    )
    queued = cli(
        "train", names[0], "--demo", demo["id"], "--population", population_id[:8], "--json"
    )
    assert queued.exit_code == 0, queued.stderr
    job = json.loads(queued.stdout)
    assert job["request"]["population"] == population_id
    assert cli("jobs", "cancel", job["id"]).exit_code == 0

    deleted = cli("population", "delete", population_id, "--json")
    assert json.loads(deleted.stdout) == {"deleted": population_id}
    assert_one_line_error(cli("population", "show", population_id), "not found")
