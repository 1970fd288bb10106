"""Vector environments of one scenario.

A remote environment's SUMO runs in the service, so several of them step well in one process
(``SyncVectorEnv``). A local one holds this process's libsumo, so several need a process each
(``AsyncVectorEnv`` with the spawn context: a fresh interpreter per SUMO, nothing inherited).
``reset(seed=s)`` seeds the i-th environment with ``s + i``, as Gymnasium does.
"""

from __future__ import annotations

from functools import partial
from typing import Any

from gymnasium.vector import AsyncVectorEnv, SyncVectorEnv, VectorEnv

from persona_client.gym.env import PersonaDrivingEnv

__all__ = ["make_vector_env"]


def make_vector_env(
    scenario: str, num_envs: int, backend: str = "local", **env_options: Any
) -> VectorEnv[Any, Any, Any]:
    """``num_envs`` environments of ``scenario`` behind one vector API (see the module)."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be at least 1, got {num_envs}")
    factories = [
        partial(PersonaDrivingEnv, scenario, backend, **env_options) for _ in range(num_envs)
    ]
    if backend == "local":
        return AsyncVectorEnv(factories, context="spawn")
    return SyncVectorEnv(factories)
