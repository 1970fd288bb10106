"""Smoke test of the step-rate benchmark (tiny budget; the figures are in docs/sim.md)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.sumo


def test_bench_json_shape() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "service.bench.sim", "--json", "--steps", "200", "--repeats", "1"],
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
