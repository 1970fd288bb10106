"""``PersonaDrivingEnv``: a Persona scenario as a Gymnasium environment.

One class, two back ends (:mod:`persona_client.gym.backends`): ``backend="local"`` runs
libsumo in this process (fast; libsumo runs one SUMO per process, so one live local
environment per process, or ``worker=True`` for a SUMO process of its own, or
:func:`persona_client.gym.make_vector_env`), ``backend="remote"`` steps a Persona session
over its WebSocket. Spaces: :mod:`persona_client.spaces`; rewards:
:mod:`persona_client.gym.reward`.

Episodes: ``reset(seed=s)`` starts the scenario with SUMO's seed ``s`` (the same seed, the
same episode); without a seed the next one is drawn from the environment's generator.
``terminated`` when the ego collides; ``truncated`` when the session ends otherwise (its end
time, the ego leaving the network, the replayed leader leaving it). ``info`` holds ``t`` [s],
``state`` (the ego row the step started from), ``applied_accel`` (what the vehicle's limits let
through of the action) and ``collision``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from persona_client import spaces as sp
from persona_client.gym.backends import Backend, backend_class
from persona_client.gym.render import RoadView
from persona_client.gym.reward import LearnedReward, default_reward

__all__ = ["PersonaDrivingEnv", "RewardFn"]

# reward(state_row, applied_accel, next_observation) -> float
RewardFn = Callable[[np.ndarray, float, dict[str, Any]], float]
CONTROLLER_PREFIX = "controller:"


class PersonaDrivingEnv(gym.Env[Any, np.ndarray]):
    """A Persona scenario (``ring_road``, ...) as a Gymnasium environment.

    ``reward``: ``"default"``, ``"controller:ctl_..."`` (that controller's learned reward,
    fetched through the client: ``base_url``/``api_key``, or ``PERSONA_URL`` /
    ``PERSONA_API_KEY``), a :class:`LearnedReward`, or a callable
    ``(state_row, applied_accel, next_observation) -> float``. ``observation``: ``"box"`` or
    ``"dict"``. Further keywords go to the back end (``worker`` for local; ``client``,
    ``base_url``, ``api_key`` for remote; ``ego``, ``leader_profile``, ``step_length`` for both).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scenario: str,
        backend: str = "local",
        *,
        reward: str | LearnedReward | RewardFn = "default",
        observation: str = "box",
        render_mode: str | None = None,
        render_size: tuple[int, int] = (1200, 330),
        **backend_options: Any,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.scenario = scenario
        self.observation_kind = observation
        self.observation_space = sp.observation_space(observation)
        self.render_mode = render_mode
        self.render_size = render_size
        self.backend: Backend = backend_class(backend)(scenario, **backend_options)
        try:
            limits = self.backend.limits
            self.limits = sp.EgoLimits(
                max_accel=float(limits["max_accel"]),
                max_decel=float(limits["max_decel"]),
                max_speed=float(limits["max_speed"]),
            )
            self.action_space = sp.action_space(self.limits)
            self._reward = self._reward_fn(reward, backend_options)
        except BaseException:
            self.backend.close()
            raise
        self.metadata = {**self.metadata, "render_fps": round(1 / self.backend.step_length)}
        self._raw: dict[str, Any] | None = None
        self._view: RoadView | None = None

    # ------------------------------------------------------------------ rewards
    def _reward_fn(self, reward: Any, options: dict[str, Any]) -> RewardFn:
        if isinstance(reward, LearnedReward):
            learned = reward
        elif callable(reward):
            return reward
        elif reward == "default":
            return self._default_reward
        elif isinstance(reward, str) and reward.startswith(CONTROLLER_PREFIX):
            learned = LearnedReward.from_artifact(
                self._download_controller(reward[len(CONTROLLER_PREFIX) :], options)
            )
        else:
            raise ValueError(
                f"reward must be 'default', 'controller:<controller id>', a LearnedReward or a "
                f"callable; got {reward!r}"
            )
        return lambda state, accel, _: float(learned(state, accel)[0])

    def _download_controller(self, controller_id: str, options: dict[str, Any]) -> bytes:
        client = getattr(self.backend, "client", None) or options.get("client")
        if client is not None:
            return bytes(client.download_controller(controller_id))
        from persona_client import Client

        with Client(options.get("base_url"), options.get("api_key")) as own:
            return bytes(own.download_controller(controller_id))

    def _default_reward(self, _: np.ndarray, accel: float, obs: dict[str, Any]) -> float:
        return default_reward(float(obs["speed"]), accel, bool(obs.get("collision")), self.limits)

    # ------------------------------------------------------------------ the Env API
    def _observation(self, raw: dict[str, Any]) -> Any:
        if self.observation_kind == "dict":
            return sp.dict_observation(raw)
        return sp.ego_observation(raw)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        sumo_seed = seed if seed is not None else int(self.np_random.integers(0, 2**31 - 1))
        self._raw = self.backend.start(int(sumo_seed))
        if self._view is not None:
            self._view.forget()  # the other vehicles' headings belong to the last episode
        return self._observation(self._raw), {"t": float(self._raw["t"]), "seed": sumo_seed}

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self._raw is None:
            raise RuntimeError("call reset() before step()")
        accel = float(np.asarray(action, dtype=np.float64).reshape(-1)[0])
        if not math.isfinite(accel):
            raise ValueError(f"the action must be a finite acceleration, got {action!r}")
        state = sp.ego_observation(self._raw)
        raw = self._raw = self.backend.step(accel)
        applied = float(raw.get("accel") or 0.0)
        reward = float(self._reward(state, applied, raw))
        terminated = bool(raw.get("collision"))
        truncated = bool(raw.get("done")) and not terminated
        info = {
            "t": float(raw["t"]),
            "state": state,
            "applied_accel": applied,
            "collision": terminated,
        }
        return self._observation(raw), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        if self._view is None:
            width, height = self.render_size
            self._view = RoadView(self.backend.describe()["geometry"], width, height)
        return self._view(self._raw)

    def close(self) -> None:
        self.backend.close()
        super().close()
