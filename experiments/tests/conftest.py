"""The experiments' tests use the library tests' small synthetic episodes."""

from __future__ import annotations

import pytest

from service.irl import Episode
from tests.unit.irl.conftest import make_episode


@pytest.fixture(scope="session")
def episode() -> Episode:
    return make_episode(seed=2)
