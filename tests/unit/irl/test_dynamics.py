import numpy as np
import pytest

import service.irl as irl
from service.irl.dynamics import CarKinematics, LearnedCarDynamics


def test_kinematics_limits_and_speed_floor():
    dyn = CarKinematics(dt=0.1)
    x = np.array([[10.0, 0.2, 0.0, 0.0], [10.0, 5.0, 5.0, 0.0]])
    xn = dyn.step(x, np.array([[-9.0], [10.0]]))
    assert xn[0, 1] == 0.0 and xn[0, 3] == -2.0  # speed floor, realised accel
    assert xn[1, 1] == 5.3  # clipped to max accel 3


@pytest.mark.slow
def test_learned_dynamics_fits_kinematics():
    rng = np.random.default_rng(0)
    x = np.column_stack(
        [rng.uniform(3, 30, 500), rng.uniform(1, 15, 500), rng.uniform(1, 15, 500), np.zeros(500)]
    )
    u = rng.uniform(-2, 2, (500, 1))
    xn = CarKinematics(dt=0.1).step(x, u)
    model = LearnedCarDynamics(0.1, seed=0)
    model.fit(x, u, xn, epochs=300)
    err = np.abs(model.step(x, u) - xn)[:, :2].max(0)
    assert err[0] < 0.05 and err[1] < 0.05


@pytest.mark.slow
def test_gbirl_with_learned_dynamics_smoke(episode):
    cfg = {"n_patterns": 200, "restarts": 1, "refine": 1, "outer_steps": 1, "dynamics": "learned"}
    res = irl.fit("gbirl", [episode], cfg)
    assert res.controller.meta["dynamics"]["kind"] == "learned"


def test_public_api():
    for name in irl.__all__:
        assert hasattr(irl, name)
    assert {"gbirl", "idm", "idm_default", "bc"} <= set(irl.ALGORITHMS)
