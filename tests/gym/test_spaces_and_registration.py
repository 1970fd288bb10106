"""The environments' ids, spaces and back-end lookup (no SUMO)."""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import gymnasium as gym
import numpy as np
import persona_client.gym as pg
import pytest
from persona_client import _plugins, spaces
from persona_client.gym import backends

from service.sim.ego import NEARBY_CAP, NEARBY_RADIUS
from service.sim.scenarios import get_scenario, list_scenarios
from service.sim.vehicle import VehicleLimits


def test_every_shipped_scenario_is_registered_under_its_camel_case_name() -> None:
    assert tuple(s.name for s in list_scenarios()) == pg.SCENARIOS
    assert pg.env_id("ring_road") == "persona/RingRoad-v0"
    assert pg.env_id("leader_replay") == "persona/LeaderReplay-v0"
    registered = {k for k in gym.registry if k.startswith("persona/")}
    assert registered == {pg.env_id(s) for s in pg.SCENARIOS}
    spec = gym.spec("persona/HighwayMerge-v0")
    assert spec.kwargs == {"scenario": "highway_merge"}
    pg.register_envs()  # again: nothing changes, no duplicate-registration warning
    assert {k for k in gym.registry if k.startswith("persona/")} == registered


def test_spaces_are_the_documented_ones() -> None:
    box = spaces.observation_space()
    assert box.shape == (5,) and box.dtype == np.float64
    assert spaces.EGO_OBSERVATION == ("speed", "gap", "leader_speed", "has_leader", "prev_accel")
    action = spaces.action_space()
    # A session's ego limits, as the server defines them.
    limits = VehicleLimits()
    assert (action.low[0], action.high[0]) == (-limits.max_decel, limits.max_accel)
    assert spaces.EgoLimits() == spaces.EgoLimits(
        limits.max_accel, limits.max_decel, limits.max_speed
    )
    # What the server's scenario description gives a session's ego, and a remote environment
    # reads from it.
    described = get_scenario("ring_road").to_public()["ego"]["limits"]
    assert described == limits.to_dict()
    assert backends.ego_limits({"ego": {"limits": described}}) == {
        "max_accel": limits.max_accel,
        "max_decel": limits.max_decel,
        "max_speed": limits.max_speed,
    }
    assert (spaces.NEARBY_CAP, spaces.NEARBY_RADIUS) == (NEARBY_CAP, NEARBY_RADIUS)
    nested = spaces.observation_space("dict")
    assert nested["nearby"].shape == (NEARBY_CAP, len(spaces.NEARBY_COLUMNS))
    with pytest.raises(ValueError, match="'box' or 'dict'"):
        spaces.observation_space("image")


def test_observation_rows_mark_no_leader_and_stay_in_the_box() -> None:
    seen = {"speed": 10.0, "gap": 20.0, "leader_speed": 9.0, "accel": -0.5}
    np.testing.assert_array_equal(spaces.ego_observation(seen), [10.0, 20.0, 9.0, 1.0, -0.5])
    free = {"speed": 11.0, "gap": None, "leader_speed": None, "accel": 0.2}
    row = spaces.ego_observation(free)
    np.testing.assert_array_equal(row, [11.0, spaces.NO_LEADER_GAP, 11.0, 0.0, 0.2])
    overlapping = spaces.ego_observation({**seen, "gap": -0.3})  # a collision
    assert overlapping[1] == 0.0 and spaces.observation_space().contains(overlapping)
    nearby = {
        **seen,
        "x": 100.0,
        "y": 5.0,
        "nearby": [{"id": "a", "x": 110.0, "y": 5.0, "speed": 8.0, "lane_index": 1}],
    }
    obs = spaces.dict_observation(nearby)
    np.testing.assert_array_equal(obs["nearby"][0], [1.0, 10.0, 0.0, 8.0, 1.0])
    assert not obs["nearby"][1:].any()
    assert spaces.observation_space("dict").contains(obs)


def test_unknown_back_end_and_missing_server_package_say_what_to_do(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    with pytest.raises(ValueError, match="'local' or 'remote'"):
        backends.backend_class("cloud")
    monkeypatch.setattr(_plugins, "entry_points", lambda group: [])
    real_import = _plugins.importlib.import_module

    def no_server(name: str) -> object:
        if name.startswith("service"):
            raise ModuleNotFoundError(f"No module named {name!r}")
        return real_import(name)

    monkeypatch.setattr(_plugins.importlib, "import_module", no_server)
    with pytest.raises(_plugins.PluginMissing, match="pip install persona-driving"):
        backends.backend_class("local")
    # drive() is the client's own (tests/deploy runs it where only the client is installed);
    # what it is handed must be a loaded controller.
    from persona_client import sumo

    with pytest.raises(TypeError, match="load_controller"):
        sumo.drive(object(), [], object())


def test_the_local_back_end_is_found_through_its_entry_point(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    class Entry:
        name = "local"

        @staticmethod
        def load() -> object:
            return "the declared back end"

    def only(group: str) -> list[Entry]:
        return [Entry()] if group == backends.BACKEND_GROUP else []

    monkeypatch.setattr(_plugins, "entry_points", only)
    assert backends.backend_class("local") == "the declared back end"


class DescribedLimits:
    """A client whose server describes an ego with limits other than the defaults."""

    def scenario(self, name: str) -> dict[str, Any]:
        limits = {"max_accel": 2.0, "max_decel": 6.5, "max_speed": 30.0, "length": 4.5}
        return {"name": name, "ego": {"limits": limits}}


def test_a_remote_environment_takes_the_limits_the_server_describes() -> None:
    env = pg.PersonaDrivingEnv("ring_road", backend="remote", client=DescribedLimits())
    try:
        assert env.limits == spaces.EgoLimits(max_accel=2.0, max_decel=6.5, max_speed=30.0)
        assert (env.action_space.low[0], env.action_space.high[0]) == (-6.5, 2.0)
    finally:
        env.close()
    # A server that does not describe them ran its sessions with the defaults.
    assert backends.ego_limits({"name": "ring_road", "ego": {}}) == asdict(spaces.EgoLimits())


def test_the_declared_entry_points_name_what_exists() -> None:
    import importlib
    import tomllib
    from pathlib import Path

    # The server declares the parts the client loads from it; the client its environments.
    root = Path(__file__).parents[2]
    server, client = (
        tomllib.loads((root / path).read_text())["project"]["entry-points"]
        for path in ("pyproject.toml", "clients/pyproject.toml")
    )
    for declared, group in (
        (server, "persona_client.backends"),
        (server, "persona_client.sumo"),
        (client, "gymnasium.envs"),
    ):
        for target in declared[group].values():
            module, _, attribute = target.partition(":")
            assert callable(getattr(importlib.import_module(module), attribute)), target
