"""Persona's scenarios as Gymnasium environments, with a driver's learned reward.

>>> import gymnasium as gym
>>> import persona_client.gym
>>> env = gym.make("persona/RingRoad-v0", backend="local")
>>> obs, info = env.reset(seed=1)

Importing this module registers ``persona/<Scenario>-v0`` for every scenario. Needs the
``gym`` extra of the client (gymnasium, numpy); the ``local`` back end needs the server
package too (it brings SUMO).
"""

from persona_client.gym.env import PersonaDrivingEnv
from persona_client.gym.registration import SCENARIOS, env_id, register_envs
from persona_client.gym.reward import LearnedReward, default_reward
from persona_client.gym.vector import make_vector_env
from persona_client.gym.wrappers import LearnedRewardWrapper

__all__ = [
    "SCENARIOS",
    "LearnedReward",
    "LearnedRewardWrapper",
    "PersonaDrivingEnv",
    "default_reward",
    "env_id",
    "make_vector_env",
    "register_envs",
]

register_envs()
