"""GBIRL's Q-policies in a compiled closed loop (``service.irl.loop_kernel.qpolicy_lanes``).

Scoring a fit's candidates, its Adam iterates and its held-out policy weights drives Q-policies
in closed loop over the calibration data: in numpy each step is some sixty small array
operations whatever the number of lanes, about 150 µs, so a 5-minute demonstration's loops
cost seconds; compiled, a lane-step is a few dozen floating-point operations. A
:class:`LanePolicy` is a batched policy (called as numpy's) that also carries its numbers,
so :func:`service.irl.episode.simulate_runs` can run the whole loop compiled: the same
operations in the same order, every gap bit for bit (tests/unit/irl/test_policy_kernel.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..artifact import Controller
from ..basis import CURVATURE_FLOOR, BasisTables, Standardizer
from ..episode import PolicyFn
from ..idm import compiled_loop_failed, compiled_loops_failed, compiled_loops_loaded

# The transforms the kernel knows, by its codes.
FEATURES = {"identity": 0, "car_inv_gap": 1, "car_idm_intent": 2}
# From how many steps a loop is run compiled even before this process has loaded the compiled
# loops: numpy's cost is per step (about 150 µs), the compiled loop's per lane-step (tens of ns)
# plus, once per process, numba's import and its cached code (about a second); a minute of
# data at 0.1 s pays for that within a fit. Once loaded, every loop runs compiled.
COMPILED_POLICY_STEPS = 600
_NONE = np.empty(0)


def _idm_numbers(p: dict[str, Any], max_decel: float) -> np.ndarray:
    """v0, T, s0, a, 2 sqrt(ab) and max_decel, as idm_accel computes 2 sqrt(ab)."""
    two_sqrt_ab = 2 * np.sqrt(p["a"] * p["b"])
    return np.array([p["v0"], p["T"], p["s0"], p["a"], two_sqrt_ab, max_decel], float)


def basis_numbers(
    tables: BasisTables,
    std: Standardizer,
    v_lo: float,
    v_hi: float,
    curvature_floor: float,
    safety: dict[str, float] | None,
) -> dict[str, Any] | None:
    """The compiled loops' arguments for a Q-policy on ``tables``'s basis under ``std`` (its
    transform, standardizer, terms, box and collision filter; the policy loop's and the outer
    loss's alike), or None where the kernels do not compute it (several controls, monomials
    of degree over 2, an unknown transform)."""
    idx = np.ascontiguousarray(tables.idx_x, dtype=np.int64)
    if tables.sel_g.shape[1] != 1 or idx.shape[1] > 2 or std.transform not in FEATURES:
        return None
    sel_g, sel_h = np.asarray(tables.sel_g)[:, 0], np.asarray(tables.sel_h)[:, 0, 0]
    terms_g, terms_h = np.flatnonzero(sel_g), np.flatnonzero(sel_h)
    intent = (
        _idm_numbers(std.transform_params, std.transform_params["max_decel"])
        if std.transform == "car_idm_intent"
        else np.zeros(6)
    )
    u_scale = float(std.u_scale[0])
    return {
        "feature": FEATURES[std.transform],
        "intent": intent,
        "x_mean": np.asarray(std.x_mean, float),
        "x_scale": np.asarray(std.x_scale, float),
        "idx": idx,
        "terms_g": terms_g.astype(np.int64),
        "coef_g": sel_g[terms_g].astype(float),
        "terms_h": terms_h.astype(np.int64),
        "coef_h": sel_h[terms_h].astype(float),
        "box": np.array([v_lo, v_hi, v_lo**2, v_hi**2, curvature_floor, u_scale], float),
        "safety": _NONE
        if not safety
        else np.array([safety["min_gap"], safety["urgent_decel"]], float),
    }


def policy_numbers(
    tables: BasisTables,
    std: Standardizer,
    W: np.ndarray,
    w_row: np.ndarray,
    v_lo: float,
    v_hi: float,
    curvature_floor: float,
    safety: dict[str, float] | None,
) -> dict[str, Any] | None:
    """qpolicy_lanes's policy arguments for the Q-policy of weights ``W`` (rows; lane i uses
    ``w_row[i]``): :func:`basis_numbers`, the weights, and no act_batch or blend."""
    numbers = basis_numbers(tables, std, v_lo, v_hi, curvature_floor, safety)
    if numbers is None:
        return None
    numbers["W"] = np.ascontiguousarray(np.atleast_2d(W), dtype=float)
    numbers["w_row"] = np.ascontiguousarray(w_row, dtype=np.int64)
    numbers["act"] = _NONE
    numbers["blend_w"] = _NONE
    numbers["blend"] = np.zeros(6)
    return numbers


@dataclass(frozen=True)
class LanePolicy:
    """A batched policy (``numpy``, as :data:`~service.irl.episode.PolicyFn`) with the numbers
    of ``loop_kernel.qpolicy_lanes`` that compute it (None: numpy's loop only)."""

    numpy: PolicyFn
    numbers: dict[str, Any] | None

    def __call__(self, s: np.ndarray, v: np.ndarray, vl: np.ndarray, ap: np.ndarray) -> Any:
        return self.numpy(s, v, vl, ap)

    def closed_loop(
        self,
        leader: np.ndarray,
        leader_step: np.ndarray,
        state: tuple[np.ndarray, np.ndarray, np.ndarray],
        dt: float,
        max_accel: float,
        max_decel: float,
        delay: int,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The closed loop's (gap, speed, accel), each (steps, lanes), compiled; None where
        numpy's serves: a short loop in a process that has not loaded the compiled loops, a
        policy the kernel does not compute, or a compiled loop that failed in this process
        (as for the IDM loops)."""
        long = len(leader) >= COMPILED_POLICY_STEPS
        if self.numbers is None or compiled_loops_failed() or not (long or compiled_loops_loaded()):
            return None
        try:
            from ..loop_kernel import qpolicy_lanes  # numba: imported on a long loop's first use

            gaps, speeds, accels = (np.empty(leader.shape) for _ in range(3))
            qpolicy_lanes(
                gaps,
                speeds,
                accels,
                *(np.ascontiguousarray(x, dtype=float) for x in state),
                np.ascontiguousarray(leader, dtype=float),
                np.ascontiguousarray(leader_step, dtype=float),
                float(dt),
                float(max_accel),
                float(max_decel),
                int(delay),
                **self.numbers,
            )
            return gaps, speeds, accels
        except Exception as exc:  # noqa: BLE001 - any failure of the compiler or its cache
            compiled_loop_failed("Q-policy", exc)
            return None


def blend_numbers(
    controller: Controller, weights: np.ndarray, intent: dict[str, Any]
) -> dict[str, Any] | None:
    """qpolicy_lanes's arguments for a qpolicy ``controller``'s ``act_batch`` blended, lane
    by lane at ``weights``, with IDM at ``intent`` (scoring's ``blend_policy``); None for
    another kind of controller or one that blends by itself."""
    if controller.kind != "qpolicy":
        return None
    parts = controller.qpolicy_parts()
    if parts.blended:
        return None
    numbers = policy_numbers(
        parts.tables,
        parts.std,
        parts.W,
        np.zeros(len(weights), np.int64),
        parts.v_lo,
        parts.v_hi,
        CURVATURE_FLOOR,
        parts.safety,
    )
    if numbers is None:
        return None
    limits = controller.limits
    numbers["act"] = np.array([*parts.free_road, limits["max_decel"], limits["max_accel"]], float)
    numbers["blend_w"] = np.ascontiguousarray(weights, dtype=float)
    numbers["blend"] = _idm_numbers(intent, limits["max_decel"])
    return numbers
