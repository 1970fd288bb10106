"""The Minari round trip of issue 21: a demonstration driven in a Persona session, exported as
a Minari dataset by the real service, replays in the Gymnasium environment of the same
scenario and seed: the dataset's actions reproduce its observations."""

from __future__ import annotations

import io
import math
import zipfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import persona_client.gym as pg
import pytest

from tests.conftest import RunningService, start_service

minari = pytest.importorskip("minari")

pytestmark = pytest.mark.sumo

STEPS = 90
SUMO_DRIVES = range(40, 52)  # steps with no command: SUMO's car-following drives, measured


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningService]:
    running = start_service(tmp_path_factory.mktemp("round-trip") / "data")
    try:
        yield running
    finally:
        running.stop()


def drive_a_session(running: RunningService, scenario: str, seed: int) -> str:
    """A demonstration of ``STEPS`` steps: commanded accelerations (one beyond the ego's
    limits, so what is kept is the applied one) and a stretch SUMO drives."""
    client = running.client()
    driver = client.create_driver(f"round trip {scenario}")
    session = client.create_session(scenario, seed=seed)
    with client.stream(session.id) as stream:
        for k in range(STEPS):
            if k in SUMO_DRIVES:
                obs = stream.step()
            else:
                obs = stream.step(acceleration=5.0 if k == 3 else 1.5 * math.sin(k / 7.0))
            assert not obs["collision"]
    demo = client.save_session_demonstration(session.id, driver.id)
    client.delete_session(session.id)
    assert demo.rows == STEPS
    assert (demo.meta["scenario"], demo.meta["seed"]) == (scenario, seed)
    return demo.id


@pytest.mark.parametrize(("scenario", "seed"), [("ring_road", 11), ("leader_replay", 4)])
def test_a_sessions_dataset_replays_in_the_environment_with_its_seed(
    service: RunningService,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    scenario: str,
    seed: int,
) -> None:
    demo_id = drive_a_session(service, scenario, seed)
    archive = service.client().download_demonstration(demo_id, "minari")
    zipfile.ZipFile(io.BytesIO(archive)).extractall(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    dataset = minari.load_dataset(f"persona/{demo_id}-v0")
    (meta,) = dataset.storage.get_episode_metadata([0])
    recorded = next(dataset.iterate_episodes())
    assert recorded.actions.shape == (STEPS - 1, 1)
    assert meta["clipped_actions"] == 0  # a session applies only what its limits allow

    # The dataset names its environment: Minari's own recover_environment() builds it.
    assert dataset.env_spec is not None and dataset.env_spec.id == pg.env_id(scenario)
    env = dataset.recover_environment()
    try:
        assert env.spec is not None and env.spec.id == pg.env_id(meta["scenario"])
        assert env.observation_space == dataset.observation_space
        assert env.action_space == dataset.action_space
        obs, _ = env.reset(seed=meta["seed"])
        replayed = [obs]
        for action in recorded.actions:
            obs, _, terminated, truncated, _ = env.step(action)
            assert not (terminated or truncated)
            replayed.append(obs)
    finally:
        env.close()
    np.testing.assert_allclose(np.array(replayed), recorded.observations, rtol=0, atol=1e-6)
    # The 5 m/s² request was recorded as what the ego's limits let through.
    assert recorded.actions[3, 0] == pytest.approx(3.0)
