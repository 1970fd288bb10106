"""Scenario metadata parsing, lookup errors and import hygiene (no SUMO started)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from service.errors import NotFound, SumoNotFound
from service.sim.scenarios import (
    ScenarioInfo,
    find_sumo_binary,
    get_scenario,
    list_scenarios,
    scenarios_root,
)
from service.sim.simulation import default_leader_profile

EXPECTED = {"ring_road", "highway_straight", "leader_replay", "urban_arterial", "highway_merge"}


def test_all_scenarios_listed_and_complete() -> None:
    infos = list_scenarios()
    assert {s.name for s in infos} >= EXPECTED
    for s in infos:
        assert s.net_file.is_file(), s.name
        assert all(p.is_file() for p in s.route_files), s.name
        assert (s.path / "README.md").is_file(), s.name
        assert s.step_length == pytest.approx(0.1)
        assert s.ego.route, s.name
        public = s.to_public()
        text = json.dumps(public)  # JSON-ready
        assert str(scenarios_root()) not in text  # no machine paths leak
        for key in ("name", "description", "step_length", "seed", "ego", "background", "lanes"):
            assert key in public


def test_leader_only_in_replay() -> None:
    assert get_scenario("leader_replay").leader is not None
    assert get_scenario("leader_replay").ego.gap == pytest.approx(25.0)
    assert get_scenario("highway_straight").leader is None
    assert get_scenario("highway_straight").lanes == 3


def test_unknown_scenario_is_not_found() -> None:
    with pytest.raises(NotFound, match="unknown scenario"):
        get_scenario("no_such_scenario")


def test_bad_toml_is_reported(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match="bad scenario.toml"):
        ScenarioInfo.from_toml({"name": "x"}, tmp_path)


def test_find_sumo_binary() -> None:
    assert find_sumo_binary("sumo").endswith("sumo")
    with pytest.raises(SumoNotFound, match="install"):
        find_sumo_binary("surely-not-a-sumo-tool")


def test_default_leader_profile_shapes() -> None:
    vs = [default_leader_profile(k * 0.1) for k in range(1200)]
    assert min(vs) == 0.0
    assert max(vs) == pytest.approx(12.0)
    assert all(0 <= v <= 12.0 for v in vs)
    sin = [default_leader_profile(k * 0.1, "sinusoid") for k in range(400)]
    assert min(sin) >= 6.0 - 1e-9 and max(sin) <= 14.0 + 1e-9


def test_api_side_modules_do_not_import_libsumo() -> None:
    code = (
        "import sys\n"
        "import service.sim.scenarios, service.sim.vehicle, service.sim.worker\n"
        "import service.sim.persona, service.sim.rollout, service.sim.simulation\n"
        "import service.bench.sim\n"
        "assert 'libsumo' not in sys.modules, 'libsumo imported'\n"
        "assert 'traci' not in sys.modules, 'traci imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
