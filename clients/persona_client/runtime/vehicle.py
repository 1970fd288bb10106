"""The ego vehicle's limits and pedal map: the one place that turns controls into acceleration.

Pure Python (no SUMO import) so the API process, the IRL code and the worker all agree on the
same numbers.

Pedal map
---------
``throttle`` and ``brake`` are pedal positions in [0, 1] (values outside are clipped). The map is
a simple longitudinal model that is monotone in each pedal, so it can be inverted by a client::

    a_drive  = max_accel * throttle * (1 - (v / max_speed)**2)  # power falls off with speed
    a_brake  = max_decel * brake                                # linear: full pedal = emergency
    a_resist = rolling_resistance + drag_coefficient * v**2     # only while moving (v > 0)
    a        = a_drive - a_brake - a_resist

With no pedal pressed the car coasts down slowly (0.1 m/s² + 0.0004·v², i.e. ≈0.46 m/s² at
30 m/s); with full throttle it tends to a top speed a little under ``max_speed``. Pressing both
pedals adds them (the brake wins at equal travel because ``max_decel > max_accel``).

Limits
------
Whatever the source (acceleration command, pedals, a controller), the acceleration that is
applied is :func:`clip_accel` of the request: within ``[-max_decel, max_accel]``, never past
``max_speed`` and never below speed 0 within one step (the car stops, it does not reverse).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

__all__ = ["VehicleLimits", "DEFAULT_LIMITS", "pedals_to_accel", "accel_to_pedals", "clip_accel"]


@dataclass(frozen=True, kw_only=True)
class VehicleLimits:
    """Physical limits of the ego (SI units)."""

    max_accel: float = 3.0
    """Largest acceleration [m/s²] (full throttle at standstill)."""
    max_decel: float = 9.0
    """Largest deceleration [m/s², positive] (emergency braking, full brake pedal)."""
    comfortable_decel: float = 4.5
    """Deceleration [m/s², positive] a normal driver does not exceed; used by SUMO's models."""
    max_speed: float = 50.0
    """Top speed [m/s] (180 km/h)."""
    length: float = 4.5
    """Vehicle length [m]."""
    width: float = 1.8
    """Vehicle width [m]."""
    min_gap: float = 2.5
    """SUMO's standstill gap [m] for the ego type (only matters when SUMO drives it)."""
    rolling_resistance: float = 0.1
    """Constant coasting deceleration [m/s²] while moving."""
    drag_coefficient: float = 0.0004
    """Aerodynamic coasting deceleration coefficient [1/m] (times v²)."""

    def __post_init__(self) -> None:
        for name in ("max_accel", "max_decel", "comfortable_decel", "max_speed", "length"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"VehicleLimits.{name} must be a positive number, got {value!r}")
        if self.comfortable_decel > self.max_decel:
            raise ValueError("VehicleLimits.comfortable_decel must not exceed max_decel")

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


DEFAULT_LIMITS = VehicleLimits()


def _unit(x: float, name: str) -> float:
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"{name} must be a finite number in [0, 1], got {x!r}")
    return min(1.0, max(0.0, x))


def pedals_to_accel(
    throttle: float, brake: float, speed: float, limits: VehicleLimits = DEFAULT_LIMITS
) -> float:
    """Acceleration [m/s²] requested by pedal positions at ``speed`` (see the module docstring).

    ``throttle`` and ``brake`` are clipped to [0, 1]. The result is a *request*: pass it through
    :func:`clip_accel` to get what is applied in a step.
    """
    t = _unit(throttle, "throttle")
    b = _unit(brake, "brake")
    v = max(0.0, float(speed))
    drive = limits.max_accel * t * max(0.0, 1.0 - (v / limits.max_speed) ** 2)
    resist = (limits.rolling_resistance + limits.drag_coefficient * v * v) if v > 0 else 0.0
    return drive - limits.max_decel * b - resist


def accel_to_pedals(
    accel: float, speed: float, limits: VehicleLimits = DEFAULT_LIMITS
) -> tuple[float, float]:
    """Inverse of :func:`pedals_to_accel`: the (throttle, brake) pair (one of them 0) for ``accel``.

    Saturates at full pedal when ``accel`` is out of reach.
    """
    v = max(0.0, float(speed))
    resist = (limits.rolling_resistance + limits.drag_coefficient * v * v) if v > 0 else 0.0
    need = float(accel) + resist
    if need >= 0:
        gain = limits.max_accel * max(0.0, 1.0 - (v / limits.max_speed) ** 2)
        return (min(1.0, need / gain) if gain > 0 else 1.0 if need > 0 else 0.0), 0.0
    return 0.0, min(1.0, -need / limits.max_decel)


def clip_accel(
    accel: float, speed: float, dt: float, limits: VehicleLimits = DEFAULT_LIMITS
) -> float:
    """The acceleration actually applied for one step of ``dt`` seconds at ``speed``.

    Clips to ``[-max_decel, max_accel]``, then so that ``speed + a*dt`` stays in
    ``[0, max_speed]`` (a car above ``max_speed`` may still brake at up to ``max_decel``).
    Raises ``ValueError`` for a non-finite request (callers decide what a NaN means).
    """
    a = float(accel)
    if not math.isfinite(a):
        raise ValueError(f"acceleration must be finite, got {accel!r}")
    if dt <= 0:
        raise ValueError(f"dt must be positive, got {dt!r}")
    v = max(0.0, float(speed))
    a = min(limits.max_accel, max(-limits.max_decel, a))
    if v + a * dt > limits.max_speed:
        a = max(-limits.max_decel, (limits.max_speed - v) / dt)
    if v + a * dt < 0.0:
        a = -v / dt
    return a
