"""Pedal map and vehicle limits (pure Python, no SUMO)."""

from __future__ import annotations

import math

import pytest

from service.sim.vehicle import (
    DEFAULT_LIMITS,
    VehicleLimits,
    accel_to_pedals,
    clip_accel,
    pedals_to_accel,
)


def test_defaults() -> None:
    lim = VehicleLimits()
    assert lim.max_accel == 3.0
    assert lim.max_decel == 9.0
    assert lim.comfortable_decel < lim.max_decel
    with pytest.raises(ValueError, match="max_accel"):
        VehicleLimits(max_accel=-1.0)
    with pytest.raises(ValueError, match="comfortable_decel"):
        VehicleLimits(comfortable_decel=10.0)


def test_pedal_map_endpoints() -> None:
    assert pedals_to_accel(0.0, 0.0, 0.0) == 0.0
    assert pedals_to_accel(1.0, 0.0, 0.0) == pytest.approx(DEFAULT_LIMITS.max_accel)
    assert pedals_to_accel(0.0, 1.0, 0.0) == pytest.approx(-DEFAULT_LIMITS.max_decel)
    # Coasting decelerates a moving car a little, more at high speed (drag).
    assert -0.2 < pedals_to_accel(0.0, 0.0, 5.0) < 0.0
    assert pedals_to_accel(0.0, 0.0, 30.0) < pedals_to_accel(0.0, 0.0, 5.0)
    # Out-of-range pedals are clipped to [0, 1].
    assert pedals_to_accel(2.0, -1.0, 0.0) == pedals_to_accel(1.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        pedals_to_accel(math.nan, 0.0, 1.0)


def test_pedal_map_monotone() -> None:
    for v in (0.0, 10.0, 30.0):
        thr = [pedals_to_accel(t / 10, 0.0, v) for t in range(11)]
        brk = [pedals_to_accel(0.0, b / 10, v) for b in range(11)]
        assert all(a < b for a, b in zip(thr, thr[1:], strict=False))
        assert all(a > b for a, b in zip(brk, brk[1:], strict=False))
    # Engine power falls with speed.
    assert pedals_to_accel(1.0, 0.0, 40.0) < pedals_to_accel(1.0, 0.0, 10.0)


@pytest.mark.parametrize("accel", [-8.0, -2.0, -0.05, 0.0, 0.7, 2.5])
@pytest.mark.parametrize("speed", [3.0, 15.0, 30.0])
def test_accel_to_pedals_inverts(accel: float, speed: float) -> None:
    t, b = accel_to_pedals(accel, speed)
    assert t == 0.0 or b == 0.0
    if t < 1.0 and b < 1.0:
        assert pedals_to_accel(t, b, speed) == pytest.approx(accel, abs=1e-9)
    else:  # out of reach: full pedal, and the request is beyond what the pedal gives
        assert abs(accel) >= abs(pedals_to_accel(t, b, speed))


def test_clip_accel_limits() -> None:
    dt = 0.1
    assert clip_accel(100.0, 10.0, dt) == DEFAULT_LIMITS.max_accel
    assert clip_accel(-100.0, 10.0, dt) == -DEFAULT_LIMITS.max_decel
    # Never below speed 0: the car stops within the step instead of reversing.
    assert clip_accel(-9.0, 0.5, dt) == pytest.approx(-5.0)
    assert clip_accel(-1.0, 0.0, dt) == 0.0
    assert 0.5 + clip_accel(-9.0, 0.5, dt) * dt >= 0.0
    # Never past max_speed.
    lim = VehicleLimits(max_speed=20.0)
    assert clip_accel(3.0, 19.9, dt, lim) == pytest.approx(1.0)
    assert 19.9 + clip_accel(3.0, 19.9, dt, lim) * dt <= 20.0 + 1e-12
    # Within limits the request passes unchanged.
    assert clip_accel(1.234, 10.0, dt) == 1.234
    with pytest.raises(ValueError):
        clip_accel(math.nan, 1.0, dt)
    with pytest.raises(ValueError):
        clip_accel(1.0, 1.0, 0.0)
