"""Smoke test of the step-rate benchmark (tiny budget; the figures are in docs/sim.md)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.sumo


# In a child process: libsumo holds one simulation per process, and pytest's is shared.
RUN = "import json; from service.bench import sim; print(json.dumps(sim.run(steps=200, repeats=1)))"


def test_bench_json_shape() -> None:
    proc = subprocess.run(
        [sys.executable, "-c", RUN],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    result = json.loads(proc.stdout)  # stdout is exactly one JSON document
    assert result["scenario"] == "highway_straight" and result["steps"] == 200
    assert set(result["steps_per_s"]) >= {"libsumo", "session", "traci"}
    assert all(v > 0 for v in result["steps_per_s"].values())
    assert "session_vs_libsumo" in result["ratios"]
