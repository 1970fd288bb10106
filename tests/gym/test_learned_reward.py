"""The learned reward is exactly the negated cost GBIRL learned (no SUMO)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from persona_client.gym import LearnedReward, LearnedRewardWrapper
from persona_client.gym.reward import default_reward
from persona_client.spaces import EgoLimits

from service.irl import Controller
from service.irl.krauss import krauss_controller
from service.irl.rewards import CarTrackingReward
from tests.unit.irl.conftest import make_episode

pytestmark = pytest.mark.slow  # one small GBIRL fit per session


def torch_cost(controller: Controller, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The cost the fit optimised: the library's own reward with the artifact's parameters."""
    form = controller.meta["reward"]
    reward = CarTrackingReward(gap_form=form["gap_form"], intent=form["intent"])
    values = {p.name: controller.parameters[p.name]["value"] for p in reward.params}
    raw = reward.raw_from_values(values)
    xt, ut = torch.as_tensor(x), torch.as_tensor(u[:, None])
    return reward.cost(xt, ut, raw).numpy()


def recorded_transitions() -> tuple[np.ndarray, np.ndarray]:
    episode = make_episode("cautious", seconds=30, seed=5)  # not the data it was fitted on
    accel = episode.kinematic_accel()
    x = np.stack([episode.gap, episode.speed, episode.leader_speed, episode.prev_accel()], 1)
    return x[:-1], accel[:-1]


def test_learned_reward_is_the_negated_cost_of_the_controller(
    gbirl_controller: Controller,
) -> None:
    reward = LearnedReward.from_artifact(gbirl_controller.to_bytes())
    assert reward.intent is not None  # the default fit has an IDM intent: the full formula
    x, u = recorded_transitions()
    rows = np.stack([x[:, 1], x[:, 0], x[:, 2], np.ones(len(x)), x[:, 3]], 1)  # ego layout
    ours = reward(rows, u)
    expected = -torch_cost(gbirl_controller, x, u)
    np.testing.assert_allclose(ours, expected, rtol=1e-12, atol=1e-15)
    assert np.ptp(ours) > 0  # it depends on the state: not a constant


def test_without_a_leader_the_reward_sees_the_controllers_virtual_leader(
    gbirl_controller: Controller,
) -> None:
    reward = LearnedReward.from_artifact(gbirl_controller.to_bytes())
    free = gbirl_controller.meta["free_road"]
    v, a = 12.0, 0.3
    virtual = np.array([[free["s0"] + free["T"] * v, v, free["v_free"], 0.1]])
    row = np.array([[v, 10_000.0, v, 0.0, 0.1]])
    expected = -torch_cost(gbirl_controller, virtual, np.array([a]))
    np.testing.assert_allclose(reward(row, [a]), expected, rtol=1e-12)


def test_controllers_without_a_learned_reward_and_junk_are_refused() -> None:
    idm = Controller(
        algorithm="idm",
        kind="idm",
        parameters={k: {"value": v} for k, v in dict(v0=30, T=1.5, s0=2, a=1, b=1.5).items()},
    )
    with pytest.raises(ValueError, match="only GBIRL controllers"):
        LearnedReward.from_artifact(idm.to_bytes())
    with pytest.raises(ValueError, match="not a persona-controller artifact"):
        LearnedReward.from_artifact(b"not a zip")
    krauss = krauss_controller(
        {"v0": 30, "T": 1.6, "s0": 2.5, "a": 1.2, "b": 2.5, "bl": 4.5},
        0.1,
        {"max_accel": 3.0, "max_decel": 9.0},
    )
    with pytest.raises(ValueError, match="Krauss model .* no learned reward"):
        LearnedReward.from_artifact(krauss.to_bytes())


def test_default_reward_is_progress_comfort_and_no_crash() -> None:
    limits = EgoLimits()
    assert default_reward(25.0, 0.0, False, limits) == pytest.approx(0.5)
    assert default_reward(25.0, 3.0, False, limits) == pytest.approx(0.4)
    assert default_reward(25.0, 0.0, True, limits) == pytest.approx(-9.5)


def test_the_wrapper_replaces_any_envs_reward(gbirl_controller: Controller) -> None:
    import gymnasium as gym

    reward = LearnedReward.from_artifact(gbirl_controller.to_bytes())
    state = np.array([10.0, 20.0, 9.0, 1.0, 0.0])

    class Stub(gym.Env[np.ndarray, np.ndarray]):
        observation_space = gym.spaces.Box(-1, 1, (1,))
        action_space = gym.spaces.Box(-1, 1, (1,))

        def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
            info = {"state": state, "applied_accel": 0.5}
            return np.zeros(1), 123.0, False, False, info

    _, r, _, _, info = LearnedRewardWrapper(Stub(), reward).step(np.zeros(1))
    assert info["env_reward"] == 123.0
    assert r == pytest.approx(float(reward(state, 0.5)[0]), rel=0, abs=0)
