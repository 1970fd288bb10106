"""Small synthetic car-following data for the irl tests (tests never read the real data)."""

from __future__ import annotations

import numpy as np
import pytest

from service.bench.synthetic import PERSONAS, idm_record, stop_and_go
from service.irl import Episode


def make_episode(persona: str = "normal", seconds: float = 80.0, seed: int = 0) -> Episode:
    leader = stop_and_go(seconds, 0.1, seed, v_max=12.0)
    cols = idm_record(PERSONAS[persona], leader, 0.1, seed)
    return Episode.from_columns(cols, name=f"{persona}-{seed}", driver=persona)


@pytest.fixture(scope="session")
def episode() -> Episode:
    return make_episode(seed=2)


@pytest.fixture(scope="session")
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def window_spacing(episode: Episode, tables, std, safety, delay: int, windows: int = 6):
    """A RolloutSpacing over ``windows`` 80-step windows spread over ``episode`` (0.1-s steps,
    the loop's limits 3 and 9 m/s^2)."""
    from service.irl.gbirl.adjoint import RolloutSpacing

    starts = np.linspace(0, len(episode) - 81, windows).astype(int)
    win = {
        "s0": episode.gap[starts],
        "v0": episode.speed[starts],
        "a0": episode.prev_accel()[starts],
        "vl": np.stack([episode.leader_speed[a : a + 80] for a in starts]),
        "obs": np.stack([episode.gap[a : a + 80] for a in starts]),
    }
    obs_sq = float((win["obs"] ** 2).sum())
    return RolloutSpacing(tables, std, win, 0.1, 3.0, 9.0, safety, delay, obs_sq)
