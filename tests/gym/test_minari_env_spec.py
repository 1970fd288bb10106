"""Which Minari datasets name a Persona environment as their ``env_spec`` (no SUMO: the
environment is built only when an episode starts)."""

from __future__ import annotations

from pathlib import Path

import persona_client.gym as pg
import pytest

from service.domain import minari_format
from tests.unit.domain.test_minari_format import _demonstration, _episode

minari = pytest.importorskip("minari")


def _exported(tmp_path: Path, name: str, scenarios: list[str | None]) -> object:
    episodes = [
        minari_format.Episode(
            **{**_episode(_demonstration(seed=i), str(i)).__dict__, "scenario": s, "seed": i}
        )
        for i, s in enumerate(scenarios)
    ]
    minari_format.write_dataset(tmp_path, f"persona/{name}-v0", episodes)
    return minari.load_dataset(f"persona/{name}-v0")


def test_a_dataset_of_one_of_our_scenarios_names_its_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    dataset = _exported(tmp_path, "ring", ["ring_road", "ring_road"])
    assert dataset.env_spec is not None
    assert dataset.env_spec.id == "persona/RingRoad-v0"
    assert dataset.env_spec.entry_point == "persona_client.gym.env:PersonaDrivingEnv"
    assert dataset.env_spec.kwargs == {"scenario": "ring_road"}
    env = dataset.recover_environment()  # builds the environment (SUMO starts on reset)
    try:
        assert isinstance(env.unwrapped, pg.PersonaDrivingEnv)
        assert env.unwrapped.scenario == "ring_road"
        assert env.observation_space == dataset.observation_space
        assert env.action_space == dataset.action_space
    finally:
        env.close()


@pytest.mark.parametrize(
    "scenarios",
    [[None], ["ring_road", "highway_merge"], ["ring_road", None], ["my_own_network"]],
    ids=["measured", "two scenarios", "with a measured trace", "not ours"],
)
def test_other_datasets_name_no_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, scenarios: list[str | None]
) -> None:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    dataset = _exported(tmp_path, "other", scenarios)
    assert dataset.env_spec is None
    with pytest.raises(ValueError, match="env_spec is None"):
        dataset.recover_environment()
