"""The second half of the product from the CLI: train --wait, controllers, evaluate, run and
artifacts, through real job processes (the local executor) and SUMO."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.cli.conftest import EXAMPLE_CSV, Cli, account_key, assert_one_line_error

pytestmark = pytest.mark.sumo


@pytest.mark.slow
def test_import_train_evaluate_run(cli: Cli, tmp_path: Path) -> None:
    cli.key = account_key(cli, "cli-flow")
    assert cli("demos", "import", str(EXAMPLE_CSV)).exit_code == 0
    demos = json.loads(cli("demos", "list", "--driver", "calm", "--json").stdout)["data"]
    demo_ids = [d["id"] for d in demos]

    # train --wait ends with the controller's calibration figure (IDM: a quick fit).
    trained = cli("train", "calm", "--demo", demo_ids[0][:9], "--algorithm", "idm", "--wait")
    assert trained.exit_code == 0, trained.stderr
    assert "calibration spacing RMSPE" in trained.stdout
    controller_id = trained.stdout.split()[1]
    assert controller_id.startswith("ctl_")

    # controllers list | show | download | activate
    listed = cli("controllers", "list")
    assert controller_id in listed.stdout and "*" in listed.stdout
    shown = json.loads(cli("controllers", "show", controller_id[:8], "--json").stdout)
    assert shown["lineage"]["demonstration_ids"] == [demo_ids[0]]
    npz = tmp_path / "c.npz"
    assert cli("controllers", "download", controller_id, "-o", str(npz)).exit_code == 0
    assert npz.read_bytes()[:2] == b"PK"
    activated = cli("controllers", "activate", controller_id, "--json")
    assert json.loads(activated.stdout)["current"] is True

    # evaluate --wait: the metrics table, the plots saved, and the training-data warning.
    plots = tmp_path / "evaluation"
    evaluated = cli(
        "evaluate",
        controller_id,
        "--demo",
        demo_ids[0],
        "--demo",
        demo_ids[1],
        "--closed-loop",
        "numpy",
        "--wait",
        "-o",
        str(plots),
    )
    assert evaluated.exit_code == 0, evaluated.stderr
    assert "spacing RMSPE" in evaluated.stdout
    assert "warning:" in evaluated.stderr and demo_ids[0] in evaluated.stderr
    assert (plots / f"trajectories_{demo_ids[0]}.png").read_bytes()[:4] == b"\x89PNG"
    assert f"plot {plots}" in evaluated.stdout
    evaluation_id = evaluated.stdout.strip().splitlines()[-1].split()[-1]
    # artifacts: list, then download one by id and all of a job by its id
    artifacts = json.loads(cli("artifacts", "list", evaluation_id, "--json").stdout)["data"]
    one = next(a for a in artifacts if a["name"] == "evaluation.json")
    saved = tmp_path / "one"
    assert cli("artifacts", "download", one["id"], "-o", str(saved)).exit_code == 0
    report = json.loads((saved / "evaluation.json").read_text())
    assert report["warnings"] and report["pairs"][0]["on_training_data"] is True
    assert report["pairs"][1]["on_training_data"] is False
    every = tmp_path / "every"
    assert cli("artifacts", "download", evaluation_id, "-o", str(every)).exit_code == 0
    assert len(list(every.iterdir())) == len(artifacts)

    # run --wait: metrics, the FCD output and the space-time plot.
    out = tmp_path / "run"
    ran = cli(
        "run",
        "ring_road",
        "--controller",
        controller_id,
        "--vehicles",
        "2",
        "--duration",
        "20",
        "--wait",
        "-o",
        str(out),
    )
    assert ran.exit_code == 0, ran.stderr
    assert "fcd " in ran.stdout and (out / "space_time.png").is_file()
    assert "metric" in ran.stdout

    # delete, then it is gone
    assert cli("controllers", "delete", controller_id).exit_code == 0
    assert_one_line_error(cli("controllers", "show", controller_id), "404")
