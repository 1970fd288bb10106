"""The environment ids: ``persona/<Scenario>-v0`` for every scenario Persona ships.

Registered on ``import persona_client.gym``. Gymnasium before 1.0 also finds them through its
plugin entry point (group ``gymnasium.envs``, declared by the client's package); Gymnasium 1.0
dropped that discovery, and ``gymnasium.make("persona_client.gym:persona/RingRoad-v0")``
imports the module on the way instead.
"""

from __future__ import annotations

import gymnasium as gym

__all__ = [
    "DEFAULT_MAX_EPISODE_STEPS",
    "SCENARIOS",
    "env_id",
    "register_envs",
    "registered_spec",
]

# The scenarios of the server's sumo_scenarios package (a test keeps the two lists equal).
SCENARIOS = ("highway_merge", "highway_straight", "leader_replay", "ring_road", "urban_arterial")
NAMESPACE = "persona"
# 100 s at the scenarios' 0.1 s step: an RL episode, not an hour-long session
# (``gymnasium.make(..., max_episode_steps=...)`` changes it).
DEFAULT_MAX_EPISODE_STEPS = 1000
ENTRY_POINT = "persona_client.gym.env:PersonaDrivingEnv"


def env_id(scenario: str) -> str:
    """``ring_road`` -> ``persona/RingRoad-v0``."""
    camel = "".join(part[:1].upper() + part[1:] for part in scenario.split("_") if part)
    return f"{NAMESPACE}/{camel}-v0"


def register_envs() -> None:
    """Register every scenario's environment (again: a no-op)."""
    for scenario in SCENARIOS:
        name = env_id(scenario)
        if name in gym.registry:
            continue
        gym.register(
            id=name,
            entry_point=ENTRY_POINT,
            kwargs={"scenario": scenario},
            max_episode_steps=DEFAULT_MAX_EPISODE_STEPS,
        )


def registered_spec(scenario: str | None) -> gym.envs.registration.EnvSpec | None:
    """The registered spec of ``scenario``'s environment (what a Minari dataset of its
    demonstrations names as its ``env_spec``), or None when it is not one of Persona's."""
    if scenario not in SCENARIOS:
        return None
    register_envs()
    return gym.spec(env_id(scenario))
