"""The environments on the local back end: libsumo in this process (or a worker process)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import persona_client.gym as pg
import pytest
from gymnasium.utils.env_checker import check_env
from persona_client.gym.render import EGO, GROUND

from service.errors import NotFound, SimulationError

pytestmark = pytest.mark.sumo


@pytest.mark.parametrize("scenario", pg.SCENARIOS)
def test_check_env_passes_in_this_process(scenario: str) -> None:
    env = pg.PersonaDrivingEnv(scenario, "local", render_mode="rgb_array")
    try:
        check_env(env, skip_render_check=False)
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.parametrize("scenario", pg.SCENARIOS)
def test_check_env_passes_on_the_registered_env_in_a_worker(scenario: str) -> None:
    # Through gymnasium.make, so the checker also makes fresh copies while this one is live:
    # that needs a SUMO process per environment.
    env = gym.make(pg.env_id(scenario), backend="local", worker=True, render_mode="rgb_array")
    try:
        check_env(env.unwrapped)
    finally:
        env.close()


def test_a_second_live_local_env_is_refused_and_nothing_breaks() -> None:
    first = pg.PersonaDrivingEnv("leader_replay", "local")
    second = pg.PersonaDrivingEnv("leader_replay", "local")
    try:
        first.reset(seed=1)
        with pytest.raises(SimulationError, match="one SUMO per process.*worker=True"):
            second.reset(seed=1)
        obs, *_ = first.step(np.array([0.5]))  # the first one still runs
        assert obs[0] > 0
        first.close()
        second.reset(seed=1)  # once it is closed, the other may start
    finally:
        first.close()
        second.close()


def test_reset_with_a_seed_reproduces_the_episode_and_actions_are_clipped() -> None:
    env = pg.PersonaDrivingEnv("ring_road", "local")
    try:
        episodes = []
        for _ in range(2):
            obs, info = env.reset(seed=7)
            trace = [obs]
            for k in range(30):
                obs, reward, terminated, truncated, info = env.step(np.array([5.0 - k * 0.4]))
                trace.append(obs)
            episodes.append(np.array(trace))
        np.testing.assert_array_equal(episodes[0], episodes[1])
        env.reset(seed=7)
        _, _, _, _, info = env.step(np.array([50.0]))
        assert info["applied_accel"] == pytest.approx(env.limits.max_accel)
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array([np.nan]))
    finally:
        env.close()


def test_dict_observation_holds_the_nearby_vehicles_and_render_draws_the_road() -> None:
    env = pg.PersonaDrivingEnv("ring_road", "local", observation="dict", render_mode="rgb_array")
    try:
        obs, _ = env.reset(seed=3)
        assert env.observation_space.contains(obs)
        assert obs["nearby"][:, 0].sum() >= 2  # the ring's cars around the ego
        frame = env.render()
        assert frame is not None and frame.shape == (330, 1200, 3) and frame.dtype == np.uint8
        assert (frame == GROUND).all(-1).mean() > 0.5  # mostly ground around the ring
        assert (frame == EGO).all(-1).any()  # the ego is drawn
    finally:
        env.close()


def test_unknown_scenario_is_not_found() -> None:
    with pytest.raises(NotFound, match="ring_road"):
        pg.PersonaDrivingEnv("moon_base", "local")


@pytest.mark.slow
def test_vector_env_runs_one_sumo_per_process() -> None:
    envs = pg.make_vector_env("leader_replay", 2, backend="local")
    try:
        obs, _ = envs.reset(seed=11)
        assert obs.shape == (2, 5)
        for _ in range(5):
            obs, rewards, *_ = envs.step(np.array([[1.0], [-1.0]]))
        assert obs[0, 0] > obs[1, 0]  # each env got its own action
    finally:
        envs.close()
