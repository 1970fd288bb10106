"""A wrapper that puts a driver's learned reward on any Persona environment."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym

from persona_client.gym.reward import LearnedReward

__all__ = ["LearnedRewardWrapper"]


class LearnedRewardWrapper(gym.Wrapper[Any, Any, Any, Any]):
    """Replaces the reward of a :class:`~persona_client.gym.PersonaDrivingEnv` (also inside a
    ``TimeLimit`` or a vector env's factory) by ``reward``: the negated learned cost of the
    state the step started from (``info["state"]``) and the acceleration applied in it
    (``info["applied_accel"]``). The original reward stays in ``info["env_reward"]``."""

    def __init__(self, env: gym.Env[Any, Any], reward: LearnedReward) -> None:
        super().__init__(env)
        self.learned = reward

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, original, terminated, truncated, info = self.env.step(action)
        info = {**info, "env_reward": original}
        reward = float(self.learned(info["state"], info["applied_accel"])[0])
        return obs, reward, terminated, truncated, info
