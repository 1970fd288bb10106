"""A stable-baselines3 PPO smoke test against the local back end with a learned reward: it
runs; it does not judge learning."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import persona_client.gym as pg
import pytest

from service.irl import Controller

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


def test_ppo_trains_a_few_thousand_steps_on_the_learned_reward(
    gbirl_controller: Controller, tmp_path: Path
) -> None:
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure

    reward = pg.LearnedReward.from_artifact(gbirl_controller.to_bytes())
    env = pg.PersonaDrivingEnv("leader_replay", "local", reward=reward)
    try:
        model = PPO("MlpPolicy", env, n_steps=512, batch_size=128, n_epochs=2, seed=0, device="cpu")
        # a logger of its own: without one, learn() leaves a log folder in the system's temp dir
        model.set_logger(configure(str(tmp_path / "sb3"), []))
        model.learn(total_timesteps=2048)
        assert model.num_timesteps >= 2048
        obs, _ = env.reset(seed=1)
        action, _ = model.predict(obs, deterministic=True)
        assert env.action_space.contains(action.astype(np.float64))
        _, r, *_ = env.step(action)
        assert np.isfinite(r) and r <= 0  # a negated cost
    finally:
        env.close()
