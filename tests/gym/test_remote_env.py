"""The environments on the remote back end, through a real service on loopback (uvicorn, real
SUMO workers, SQLite, the job workers for one GBIRL training)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import persona_client.gym as pg
import pytest
from gymnasium.utils.env_checker import check_env

from service.irl import Controller
from service.sim.vehicle import VehicleLimits
from tests.conftest import RunningService, start_service
from tests.gym.conftest import SMALL_GBIRL
from tests.gym.test_learned_reward import torch_cost

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[RunningService, str]]:
    """A service and one driver's GBIRL controller (a synthetic persona's recording)."""
    running = start_service(
        Path(tmp_path_factory.mktemp("gym")) / "data",
        env={"PERSONA_EXECUTOR": "local", "PERSONA_WORKERS": "1"},
    )
    try:
        client = running.client()
        driver = client.create_driver("gym")
        demo = client.record_persona(driver.id, duration_s=60, seed=3)
        job = client.train(driver.id, [demo.id], algorithm="gbirl", config=SMALL_GBIRL)
        done = client.wait_job(job.id, timeout=900)
        assert done["status"] == "succeeded", done.get("error")
        (controller,) = client.list_controllers(driver.id)["data"]
        yield running, controller["id"]
    finally:
        running.stop()


def remote(running: RunningService, **options: Any) -> dict[str, Any]:
    return {"backend": "remote", "base_url": running.url, "api_key": running.admin_key, **options}


@pytest.mark.parametrize("scenario", pg.SCENARIOS)
def test_check_env_passes_through_the_service(
    trained: tuple[RunningService, str], scenario: str
) -> None:
    running, _ = trained
    env = gym.make(pg.env_id(scenario), render_mode="rgb_array", **remote(running))
    try:
        check_env(env.unwrapped)
    finally:
        env.close()
    assert running.client().list_sessions().count == 0  # every episode's session was ended


def test_a_remote_episode_is_the_local_episode_of_the_same_seed(
    trained: tuple[RunningService, str],
) -> None:
    running, _ = trained
    traces, limits = [], []
    for options in (remote(running), {"backend": "local"}):
        env = pg.PersonaDrivingEnv("ring_road", **options)
        try:
            limits.append((env.limits, env.action_space))
            obs, _ = env.reset(seed=5)
            trace = [obs]
            for k in range(40):
                trace.append(env.step(np.array([np.sin(k / 5.0)]))[0])
            traces.append(np.array(trace))
        finally:
            env.close()
    np.testing.assert_allclose(traces[0], traces[1], rtol=0, atol=1e-9)
    # The remote environment's action box is the one the server's sessions drive with.
    assert limits[0] == limits[1]
    described = running.client().scenario("ring_road")["ego"]["limits"]
    assert limits[0][0].max_accel == described["max_accel"] == VehicleLimits().max_accel


def test_the_controllers_learned_reward_is_its_negated_cost(
    trained: tuple[RunningService, str],
) -> None:
    running, controller_id = trained
    artifact = Controller.from_bytes(running.client().download_controller(controller_id))
    env = pg.PersonaDrivingEnv(
        "leader_replay", reward=f"controller:{controller_id}", **remote(running)
    )
    states, applied, rewards = [], [], []
    try:
        env.reset(seed=2)
        for k in range(60):
            _, reward, terminated, truncated, info = env.step(np.array([1.5 * np.cos(k / 8)]))
            states.append(info["state"])
            applied.append(info["applied_accel"])
            rewards.append(reward)
    finally:
        env.close()
    rows = np.array(states)
    assert rows[:, 3].all()  # always behind the replayed leader here
    x = np.stack([rows[:, 1], rows[:, 0], rows[:, 2], rows[:, 4]], 1)
    expected = -torch_cost(artifact, x, np.array(applied))
    np.testing.assert_allclose(rewards, expected, rtol=1e-12, atol=1e-15)


def test_an_unknown_controller_is_a_clear_error(trained: tuple[RunningService, str]) -> None:
    running, _ = trained
    from persona_client import NotFoundError

    with pytest.raises(NotFoundError):
        pg.PersonaDrivingEnv("ring_road", reward="controller:ctl_nope", **remote(running))
    assert running.client().list_sessions().count == 0
