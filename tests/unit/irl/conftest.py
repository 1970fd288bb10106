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
