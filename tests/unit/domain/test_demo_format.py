"""The demonstration format's episode logic: one sort instead of one pass per episode.

The checks and the derived acceleration must be exactly those of the per-episode definition
(each episode's rows in file order, wherever they are in the file).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from service.domain import demo_format
from tests.conftest import idm_follower


def _reference_accel(speed: np.ndarray, t: np.ndarray, episodes: np.ndarray) -> np.ndarray:
    """The per-episode definition (what the service computed before)."""
    accel = np.zeros_like(speed)
    for episode in np.unique(episodes):
        index = np.flatnonzero(episodes == episode)
        if len(index) > 1:
            diff = np.diff(speed[index]) / np.diff(t[index])
            accel[index[:-1]] = diff
            accel[index[-1]] = diff[-1]
    return accel


def _interleaved(seed: int) -> pd.DataFrame:
    """Seven episodes of random lengths (some of one row) whose rows alternate in the file."""
    rng = np.random.default_rng(seed)
    parts = []
    for episode in range(7):
        n = int(rng.integers(1, 40))
        parts.append(
            pd.DataFrame(
                {
                    "t": 100 * episode + np.arange(n) * 0.1,
                    "speed": 10 + np.cumsum(rng.normal(0, 0.05, n)),
                    "gap": rng.uniform(1, 50, n),
                    "leader_speed": rng.uniform(0, 20, n),
                    "episode": float(6 - episode),  # labels not in file order
                }
            )
        )
    frame = pd.concat(parts, ignore_index=True)
    # Sorting by the time within the episode interleaves the episodes row by row and keeps
    # each episode's own order.
    return frame.sort_values("t", key=lambda t: t % 100, kind="stable").reset_index(drop=True)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_derived_accel_matches_the_per_episode_definition(seed: int) -> None:
    frame = _interleaved(seed)
    canonical = demo_format.validate(frame, max_rows=10_000)
    expected = _reference_accel(
        frame.speed.to_numpy(), frame.t.to_numpy(), frame.episode.to_numpy()
    )
    np.testing.assert_allclose(canonical.columns["accel"], expected, rtol=1e-12, atol=1e-12)
    assert canonical.stats["episodes"] == 7


def test_a_backwards_step_in_a_later_episode_names_its_row() -> None:
    frame = idm_follower(40).assign(episode=np.repeat([0.0, 1.0], 20))
    frame.loc[30, "t"] = frame.loc[28, "t"]  # episode 1's rows are 20..39
    with pytest.raises(demo_format.InvalidDemonstration, match="'t', row 30"):
        demo_format.validate(frame, max_rows=1000)


def test_episodes_restart_their_clock() -> None:
    first, second = idm_follower(30), idm_follower(30, seed=1)
    frame = pd.concat([first.assign(episode=0), second.assign(episode=1)], ignore_index=True)
    canonical = demo_format.validate(frame, max_rows=1000)
    assert canonical.dt == pytest.approx(0.1) and canonical.stats["episodes"] == 2


def test_multi_driver_split_keeps_first_appearance_order_and_names() -> None:
    a, b = idm_follower(12), idm_follower(12, seed=1)
    frame = pd.concat(
        [a.assign(driver_id="007", episode_id="x"), b.assign(driver_id="bob", episode_id="y")]
    )
    split = list(demo_format.split_multi_driver(frame))
    assert [(d, e, len(c["t"])) for d, e, c in split] == [("007", "x", 12), ("bob", "y", 12)]
    np.testing.assert_array_equal(split[1][2]["speed"], b.speed.to_numpy())


def test_a_bad_cell_in_an_import_names_the_episode_and_its_row() -> None:
    a, b = idm_follower(12), idm_follower(12, seed=1).astype({"gap": object})
    b.loc[4, "gap"] = "x"
    frame = pd.concat(
        [a.assign(driver_id="d1", episode_id="e1"), b.assign(driver_id="d2", episode_id="e2")]
    )
    with pytest.raises(demo_format.InvalidDemonstration, match="'d2', episode 'e2'.*row 4"):
        list(demo_format.split_multi_driver(frame))
