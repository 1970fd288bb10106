"""Progress of long benchmarks: on stderr, with the time left, and never in the JSON."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from service.bench.personas import PERSONAS, idm_record, stop_and_go
from service.bench.progress import BenchProgress, clock_text, progress_line
from service.cli import app


def test_clock_text() -> None:
    assert clock_text(0.4) == "0s"
    assert clock_text(42) == "42s"
    assert clock_text(185) == "3m05s"
    assert clock_text(3725) == "1h02m"


def test_line_estimates_the_rest_from_the_mean_so_far() -> None:
    assert progress_line("episode", 0, 4, 3.0) == "episode 0/4, 3s elapsed"
    line = progress_line("episode", 1, 4, 30.0, "ring-01: gbirl 0.2")
    assert line == "episode 1/4, 30s elapsed, about 1m30s left: ring-01: gbirl 0.2"
    assert progress_line("fit", 4, 4, 50.0).endswith("about 0s left")


def test_plain_lines_when_not_a_terminal() -> None:
    now = [100.0]
    out = io.StringIO()
    report = BenchProgress("episode", 3, stream=out, clock=lambda: now[0])
    now[0] = 110.0
    report.step("first")
    now[0] = 130.0
    report.step()
    lines = out.getvalue().splitlines()
    assert lines == [
        "episode 1/3, 10s elapsed, about 20s left: first",
        "episode 2/3, 30s elapsed, about 15s left",
    ]


def test_live_bar_draws_on_its_stream() -> None:
    out = io.StringIO()
    with BenchProgress("fit", 2, stream=out, live=True) as report:
        report.step("idm on calm")
        report.step("idm on busy")
    assert "fit" in out.getvalue() and "2/2" in out.getvalue()


def _two_drivers_csv(path: Path) -> Path:
    rows = ["driver_id,episode_id,t,speed,gap,leader_speed,accel"]
    for k, name in enumerate(("normal", "cautious")):
        leader = stop_and_go(40.0, 0.1, k, v_max=12.0)
        cols = idm_record(PERSONAS[name], leader, 0.1, k)
        for i in range(len(leader)):
            vals = (cols[c][i] for c in ("t", "speed", "gap", "leader_speed", "accel"))
            rows.append(f"{name},{name}-{k}," + ",".join(f"{float(x):.4f}" for x in vals))
    path.write_text("\n".join(rows) + "\n")
    return path


def test_bench_stdout_stays_json_while_stderr_reports_progress(tmp_path: Path) -> None:
    data = _two_drivers_csv(tmp_path / "two.csv")
    runner = CliRunner()
    res = runner.invoke(
        app,
        ["bench", "realdata", "--data", str(data), "--algorithms", "idm_default", "--json"],
    )
    assert res.exit_code == 0, res.stderr
    result = json.loads(res.stdout)  # nothing but the JSON on stdout
    assert result["episodes"] == 2
    assert np.isfinite(result["algorithms"]["idm_default"]["median_spacing_rmspe"])
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert lines[0].startswith("episode 1/2, ") and "left: normal-0: idm_default" in lines[0]
    assert lines[1].startswith("episode 2/2, ")


def test_vdp_reports_its_stages_on_stderr(capsys) -> None:  # type: ignore[no-untyped-def]
    from service.bench import vdp

    result = vdp.run(n_patterns=50, iterations=20, irl_steps=2, horizon_s=1.0, progress=True)
    captured = capsys.readouterr()
    assert captured.out == ""  # the JSON is the caller's to print
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert [line.split(",")[0] for line in lines] == ["stage 1/3", "stage 2/3", "stage 3/3"]
    assert result["config"]["irl_steps"] == 2 and "irl" in result
