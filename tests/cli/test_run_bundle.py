"""A run's replay bundle through the real service: it loads in headless SUMO and replays the
run's vehicles, and ``persona runs replay`` says (or runs) the one command."""

from __future__ import annotations

import json
import shutil
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from tests.cli.conftest import EXAMPLE_CSV, Cli, account_key, assert_one_line_error

pytestmark = pytest.mark.sumo


def test_a_run_bundle_replays_in_sumo(cli: Cli, tmp_path: Path) -> None:
    cli.key = account_key(cli, "cli-bundle")
    assert cli("demos", "import", str(EXAMPLE_CSV)).exit_code == 0
    demo = json.loads(cli("demos", "list", "--driver", "calm", "--json").stdout)["data"][0]
    trained = cli("train", "calm", "--demo", demo["id"], "--algorithm", "idm", "--wait")
    assert trained.exit_code == 0, trained.stderr
    controller_id = trained.stdout.split()[1]
    ran = cli(
        "run", "ring_road", "--controller", controller_id, "--vehicles", "2",
        "--duration", "20", "--wait", "-o", str(tmp_path / "run"),
    )  # fmt: skip
    assert ran.exit_code == 0, ran.stderr
    run_id = ran.stdout.strip().splitlines()[-1].split()[-1]

    saved = cli("runs", "bundle", run_id, "-o", str(tmp_path / "bundle"), "--json")
    assert saved.exit_code == 0, saved.stderr
    config = Path(json.loads(saved.stdout)["config"])
    names = {p.name for p in config.parent.iterdir()}
    assert names == {"bundle.sumocfg", "net.net.xml", "routes.rou.xml", "fcd.xml", "metrics.json"}

    fcd_vehicles = {v.get("id") for v in ET.parse(config.parent / "fcd.xml").iter("vehicle")}
    routes = ET.parse(config.parent / "routes.rou.xml").getroot()
    replayed = {v.get("id"): v for v in routes.iter("vehicle")}
    assert set(replayed) == fcd_vehicles
    controlled = {
        v["id"] for v in json.loads((config.parent / "metrics.json").read_text())["vehicles"]
    }
    assert len(controlled) == 2
    assert {i for i, v in replayed.items() if v.get("color") == "1,0,0"} == controlled

    sumo = shutil.which("sumo")
    assert sumo, "sumo is a dependency (eclipse-sumo)"
    stats = tmp_path / "stats.xml"
    done = subprocess.run(
        [sumo, "-c", str(config), "--statistic-output", str(stats)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "Error" not in done.stderr, done.stderr
    loaded = ET.parse(stats).getroot().find("vehicles")
    assert loaded is not None and int(loaded.get("inserted", 0)) == len(replayed)

    # replay without launching prints the one command; the bundle is saved again.
    printed = cli("runs", "replay", run_id[:8], "-o", str(tmp_path / "again"), "--no-launch")
    assert printed.exit_code == 0, printed.stderr
    command = printed.stdout.strip()
    assert command.endswith(f"-c {tmp_path / 'again' / 'bundle.sumocfg'}")
    assert "sumo-gui" in command


def test_a_bundle_of_what_is_not_a_succeeded_run_is_refused(cli: Cli, tmp_path: Path) -> None:
    cli.key = account_key(cli, "cli-bundle-mistakes")
    assert_one_line_error(cli("runs", "bundle", "job_0123456789abcdef"), "404")
