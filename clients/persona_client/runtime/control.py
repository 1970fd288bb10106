"""How a controller drives a SUMO vehicle: one implementation for sessions, traffic runs and
:func:`~persona_client.runtime.drive.drive` in a user's own simulation.

- **The leader look-ahead** -- :func:`leader_ahead`: the nearest vehicle ahead within
  :data:`LEADER_LOOKAHEAD`, with SUMO's gap turned into a bumper-to-bumper gap.
- **The delay line** -- :class:`Pilot`: one per driven vehicle; the controller acts on what its
  driver perceived ``reaction_delay_s`` ago
  (:class:`~persona_client.runtime.delay.ObservationDelay`,
  the same line the numpy closed loops of the IRL library use, so SUMO and numpy agree).
- **The safety envelope** -- :func:`would_collide`: a step whose predicted gap falls below
  :data:`MIN_SAFE_GAP_M`, or whose time to collision falls below :data:`TTC_THRESHOLD_S`, is
  handed to SUMO's car-following model instead (an intervention).
- **The set-speed rule** -- :func:`next_speed` and :func:`set_speed_mode`: a commanded step sets
  the next speed ``v + a*dt`` with all of SUMO's checks off (speed mode 0); a step SUMO drives
  goes back to speed mode 31 with the speed released (``setSpeed(-1)``).

Pure Python + numpy: the SUMO calls go through the ``vehicle`` domain handed in (libsumo's or
TraCI's ``vehicle``), so this module never imports SUMO and its rules are unit-testable.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .artifact import Controller

__all__ = [
    "LEADER_LOOKAHEAD",
    "MIN_SAFE_GAP_M",
    "SPEED_MODE_MANUAL",
    "SPEED_MODE_SUMO",
    "TTC_THRESHOLD_S",
    "Pilot",
    "leader_ahead",
    "next_speed",
    "set_speed_mode",
    "would_collide",
]

LEADER_LOOKAHEAD = 250.0  # m; beyond it a vehicle has no leader (free road)
SPEED_MODE_MANUAL = 0  # every SUMO check off: the command is the speed
SPEED_MODE_SUMO = 31  # SUMO's default: safe speed, accel/decel limits, right of way
TTC_THRESHOLD_S = 1.0
MIN_SAFE_GAP_M = 0.5


class Pilot:
    """A controller at the wheel of one vehicle, with its driver's reaction delay as a delay line.

    Each call of :meth:`perceive` (or of the pilot itself on a session's observation) is one
    closed-loop step: this step's observation ``(gap, speed, leader_speed, prev_accel)`` goes
    into the line and the one from ``delay_steps`` steps before comes out (at the start: the
    first one seen, the state the driver found). :meth:`reset` forgets what was seen: a
    controller that gets the wheel back from a human starts afresh. Picklable, so it can travel
    to a worker process.
    """

    def __init__(self, controller: Controller, dt: float) -> None:
        # The delay line holds numpy arrays; imported here so a plain session (no controller)
        # does not load numpy.
        from .delay import ObservationDelay, delay_steps  # noqa: PLC0415

        self.controller = controller
        self.delay_steps = delay_steps(getattr(controller, "reaction_delay_s", 0.0), dt)
        self._line = ObservationDelay(self.delay_steps)

    def reset(self) -> None:
        self._line.reset()

    def perceive(self, observation: tuple[Any, ...]) -> tuple[Any, ...]:
        """What the driver perceives this step (this step's observation when undelayed)."""
        if not self.delay_steps:
            return observation
        return self._line.delayed(observation)

    def __call__(self, observation: Mapping[str, Any]) -> float:
        """The controller's acceleration [m/s²] for this step of a session's observation
        (``gap``, ``speed``, ``leader_speed``, ``accel``: the previous step's); a None or NaN
        gap or leader speed means no leader."""
        gap, leader_speed = observation["gap"], observation["leader_speed"]
        seen = self.perceive(
            (
                math.nan if gap is None else gap,
                observation["speed"],
                math.nan if leader_speed is None else leader_speed,
                observation["accel"],
            )
        )
        return float(self.controller.act_batch(*seen)[0])


def leader_ahead(vehicle: Any, vid: str, min_gap: float) -> tuple[str, float] | None:
    """``(leader id, bumper-to-bumper gap)`` of the nearest vehicle ahead of ``vid`` within
    :data:`LEADER_LOOKAHEAD`, or None on a free road. ``min_gap``: ``vid``'s minGap, because
    SUMO measures the gap from the follower's front bumper plus its minGap."""
    lead = vehicle.getLeader(vid, LEADER_LOOKAHEAD)
    if lead and lead[0]:
        return lead[0], float(lead[1]) + min_gap
    return None


def would_collide(
    gap: float | None, speed: float, leader_speed: float | None, accel: float, dt: float
) -> bool:
    """The safety envelope: after a step of ``accel`` for ``dt``, would the gap to the leader
    fall below :data:`MIN_SAFE_GAP_M` or the time to collision below :data:`TTC_THRESHOLD_S`?
    Then SUMO's own car-following drives the step instead (an intervention). Without a leader
    (``gap`` or ``leader_speed`` None or NaN) nothing is in the way."""
    if gap is None or leader_speed is None or not math.isfinite(gap):
        return False
    next_v = max(0.0, speed + accel * dt)
    next_gap = gap + (leader_speed - 0.5 * (speed + next_v)) * dt
    if next_gap < MIN_SAFE_GAP_M:
        return True
    closing = next_v - leader_speed
    return closing > 0 and next_gap / closing < TTC_THRESHOLD_S


def next_speed(speed: float, accel: float, dt: float, max_speed: float = math.inf) -> float:
    """The speed to set for a commanded step: ``speed + accel*dt`` within ``[0, max_speed]``.

    Never negative: ``setSpeed`` with a negative value (even -1e-17 from rounding at a stop)
    would tell SUMO to hand the speed back to its car-following model.
    """
    return min(max(0.0, speed + accel * dt), max_speed)


def set_speed_mode(vehicle: Any, vid: str, manual: bool) -> None:
    """Put ``vid`` under command (every SUMO check off, the set speed is the next speed) or
    give it back to SUMO's car-following model (SUMO's default speed mode, speed released)."""
    if manual:
        vehicle.setSpeedMode(vid, SPEED_MODE_MANUAL)
    else:
        vehicle.setSpeedMode(vid, SPEED_MODE_SUMO)
        vehicle.setSpeed(vid, -1.0)  # hand the speed back to the car-following model
