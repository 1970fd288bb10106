import numpy as np
import pytest

from service.irl import Episode, closed_loop, spacing_rmspe, speed_rmse


def test_from_columns_derives_accel_and_dt():
    t = np.arange(0, 10, 0.1)
    v = np.linspace(-0.01, 5, len(t))
    ep = Episode.from_columns({"t": t, "speed": v, "gap": 5 + t, "leader_speed": v + 1})
    assert ep.dt == pytest.approx(0.1)
    assert ep.speed.min() == 0.0  # negative noise clipped
    assert np.allclose(ep.accel[5:-5], 5.01 / 9.9, atol=1e-6)
    a, b = ep.split(0.7)
    assert len(a) == 70 and len(b) == 30


def test_validation_messages():
    t = np.arange(5.0)
    with pytest.raises(ValueError, match="gap"):
        Episode.from_columns({"t": t, "speed": t, "gap": -t, "leader_speed": t})
    with pytest.raises(ValueError, match="length"):
        Episode(t=t, speed=t, gap=t + 1, leader_speed=t[:3], accel=t, dt=1.0)
    with pytest.raises(ValueError, match="non-finite"):
        Episode(t=t, speed=t * np.nan, gap=t + 1, leader_speed=t, accel=t, dt=1.0)
    with pytest.raises(ValueError, match="missing"):
        Episode.from_columns({"t": t})


def test_metrics_and_closed_loop_kinematics():
    assert spacing_rmspe([1, 2], [1, 2]) == 0.0
    assert speed_rmse([1, 3], [1, 1]) == pytest.approx(np.sqrt(2))

    class Brake:
        limits = {"max_accel": 3.0, "max_decel": 9.0}

        def act_batch(self, gap, speed, leader_speed, prev_accel):
            return np.full_like(speed, -20.0)

    out = closed_loop(Brake(), np.full(20, 5.0), v0=2.0, s0=10.0, dt=0.1)
    assert out["speed"].min() >= 0 and out["accel"].min() >= -9.0
    assert out["speed"][-1] == 0.0
