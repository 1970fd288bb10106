"""The thesis's failure on car data (regulation cost), reproduced, and its fix (tracking)."""

import numpy as np
import pytest

from service.irl import closed_loop, make_config, spacing_rmspe
from service.irl.gbirl import fit_gbirl
from service.irl.rewards import CarRegulationCost

SMALL = {"n_patterns": 400, "restarts": 3, "refine": 1, "outer_steps": 3}


def _run(c, val):
    return closed_loop(c, val.leader_speed, v0=val.speed[0], s0=val.gap[0], dt=val.dt)


@pytest.mark.slow
def test_regulation_cost_stops_the_car_tracking_reward_follows(episode):
    cal, val = episode.split(0.7)
    # Plain RL with the regulation cost (thesis weights, no IRL): the optimum is standing still.
    rl_only = make_config("gbirl", {**SMALL, "restarts": 1, "outer_steps": 0})
    reg = _run(fit_gbirl([cal], rl_only, reward=CarRegulationCost()).controller, val)
    assert reg["speed"][-50:].mean() < 0.2 * val.speed[-50:].mean()
    # IRL cannot rescue a cost whose minimum is the origin: the best fit stays poor ...
    cfg = make_config("gbirl", SMALL)
    irl_reg = _run(fit_gbirl([cal], cfg, reward=CarRegulationCost()).controller, val)
    e_bad = spacing_rmspe(irl_reg["gap"], val.gap)
    # ... while the tracking reward (learned s0, T, v_free, weights) follows the driver.
    good = _run(fit_gbirl([cal], cfg).controller, val)
    e_good = spacing_rmspe(good["gap"], val.gap)
    assert e_good < 0.3 and e_good < e_bad / 2, (e_good, e_bad)
    assert np.all(good["speed"] >= 0)
