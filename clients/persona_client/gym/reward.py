"""Rewards of the driving environments: the default one, and a driver's learned reward.

Default reward (every scenario), per step of ``dt`` seconds::

    r = v' / max_speed - 0.1 * (a / max_accel)**2 - 10 * collision

``v'`` is the ego's speed after the step, ``a`` the acceleration applied over it and
``collision`` 1 when the ego collided in it (the episode then terminates): progress, a little
comfort, and no crashes.

Learned reward (``reward="controller:ctl_..."``): the stage cost GBIRL learned for one driver,
negated, on the state before the step and the acceleration applied in it, in SI units::

    c = w_gap e_gap**2 + w_dv (vl - v)**2 + w_v (v - v_free)**2 + comfort**2
        + w_jerk (a - a_prev)**2

with ``s_des = s0 + T v``; ``e_gap = s - s_des`` (gap form ``linear``) or
``s_des (s_des / max(s, 0.5) - 1)`` (``ratio``); ``comfort = a`` or, when the fit had an IDM
intent, ``a - a_IDM(s, v, vl)``. Without a leader the state is the controller's virtual leader
(the driver's own desired gap ahead, at their free speed), as the controller itself sees it.
Everything is read from the controller artifact with numpy alone (no pickle): the parameters
are the artifact's ``parameters``, the form its ``meta["reward"]``.
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from persona_client.spaces import EgoLimits

__all__ = ["LearnedReward", "default_reward"]

ARTIFACT_FORMAT = "persona-controller"
COMFORT_WEIGHT = 0.1
COLLISION_PENALTY = 10.0


def default_reward(next_speed: float, accel: float, collision: bool, limits: EgoLimits) -> float:
    """The default reward of one step (see the module docstring)."""
    return (
        next_speed / limits.max_speed
        - COMFORT_WEIGHT * (accel / limits.max_accel) ** 2
        - COLLISION_PENALTY * float(collision)
    )


def _header(artifact: bytes) -> dict[str, Any]:
    try:
        npz = np.load(io.BytesIO(artifact), allow_pickle=False)
        head = json.loads(bytes(npz["__header__"]).decode())
    except Exception as exc:  # not an npz, no header, not JSON: all the same to a caller
        raise ValueError(f"not a {ARTIFACT_FORMAT} artifact: {exc}") from exc
    if not isinstance(head, dict) or head.get("format") != ARTIFACT_FORMAT:
        raise ValueError(f"not a {ARTIFACT_FORMAT} artifact")
    return head


def _idm(s: np.ndarray, v: np.ndarray, vl: np.ndarray, p: Mapping[str, float]) -> np.ndarray:
    # The intent's IDM as the server's library computes it (service.irl.idm.idm_accel).
    sstar = p["s0"] + np.maximum(0.0, v * p["T"] + v * (v - vl) / (2 * np.sqrt(p["a"] * p["b"])))
    acc = p["a"] * (1 - (v / p["v0"]) ** 4 - (sstar / np.maximum(s, 0.1)) ** 2)
    return np.asarray(np.clip(acc, -p["max_decel"], p["a"]))


@dataclass(frozen=True)
class LearnedReward:
    """A driver's learned reward: ``reward(ego_rows, accel) = -cost`` (module docstring)."""

    values: dict[str, float]
    gap_form: str
    intent: dict[str, float] | None
    free_road: dict[str, float]

    @classmethod
    def from_artifact(cls, artifact: bytes) -> LearnedReward:
        """The reward of a controller artifact (a GBIRL controller's ``.npz``)."""
        head = _header(artifact)
        form = (head.get("meta") or {}).get("reward") or {}
        if head.get("kind") == "krauss":
            raise ValueError(
                "this controller is SUMO's Krauss model (GBIRL's choice where the driver's data "
                "said overwhelmingly that they drive as Krauss does): it has no learned reward"
            )
        if head.get("kind") != "qpolicy" or form.get("kind") != "car_tracking":
            raise ValueError(
                f"this {head.get('algorithm')!r} controller has no learned reward (only GBIRL "
                "controllers carry one)"
            )
        values = {k: float(p["value"]) for k, p in head["parameters"].items()}
        free = head["meta"].get("free_road", {})
        return cls(
            values=values,
            gap_form=str(form.get("gap_form") or "linear"),
            intent={k: float(v) for k, v in form["intent"].items()} if form.get("intent") else None,
            free_road={
                "s0": float(free.get("s0", 2.0)),
                "T": float(free.get("T", 1.5)),
                "v_free": float(free.get("v_free", 30.0)),
            },
        )

    def cost(
        self, gap: Any, speed: Any, leader_speed: Any, prev_accel: Any, accel: Any
    ) -> np.ndarray:
        """The stage cost per state (arrays; a NaN gap or leader speed means no leader)."""
        v = np.atleast_1d(np.asarray(speed, dtype=np.float64))
        s = np.broadcast_to(np.asarray(gap, dtype=np.float64), v.shape)
        vl = np.broadcast_to(np.asarray(leader_speed, dtype=np.float64), v.shape)
        ap = np.broadcast_to(np.asarray(prev_accel, dtype=np.float64), v.shape)
        a = np.broadcast_to(np.asarray(accel, dtype=np.float64), v.shape)
        free = ~np.isfinite(s) | ~np.isfinite(vl)
        if free.any():
            fr = self.free_road
            s = np.where(free, fr["s0"] + fr["T"] * v, s)
            vl = np.where(free, fr["v_free"], vl)
        p = self.values
        sdes = p["s0"] + p["T"] * v
        ratio = self.gap_form == "ratio"
        eg = sdes * (sdes / np.maximum(s, 0.5) - 1.0) if ratio else s - sdes
        comfort = a if self.intent is None else a - _idm(s, v, vl, self.intent)
        w_v, v_free = p.get("w_v", 0.0), p.get("v_free", 0.0)
        return np.asarray(
            p["w_gap"] * eg**2
            + p["w_dv"] * (vl - v) ** 2
            + w_v * (v - v_free) ** 2
            + comfort**2
            + p["w_jerk"] * (a - ap) ** 2
        )

    def __call__(self, ego: np.ndarray, accel: Any) -> np.ndarray:
        """``-cost`` of ego observation rows (the environment's layout) and the accelerations
        applied from them."""
        rows = np.atleast_2d(np.asarray(ego, dtype=np.float64))
        has_leader = rows[:, 3] > 0.5
        gap = np.where(has_leader, rows[:, 1], np.nan)
        leader_speed = np.where(has_leader, rows[:, 2], np.nan)
        return -self.cost(gap, rows[:, 0], leader_speed, rows[:, 4], accel)
