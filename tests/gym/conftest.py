"""Shared pieces of the Gymnasium environment tests."""

from __future__ import annotations

import pytest

from service.irl import Controller, fit, make_config
from tests.unit.irl.conftest import make_episode

# A small GBIRL fit (about 20 s on one core): enough for a controller with a learned reward.
SMALL_GBIRL = {"n_patterns": 300, "restarts": 2, "refine": 1, "outer_steps": 2}


@pytest.fixture(scope="session")
def gbirl_controller() -> Controller:
    episodes = [make_episode(seconds=60, seed=2)]
    return fit("gbirl", episodes, make_config("gbirl", SMALL_GBIRL)).controller
