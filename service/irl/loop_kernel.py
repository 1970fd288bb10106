"""The IDM closed loop over many lanes, compiled (numba).

An IDM search scores each candidate by driving it in closed loop over a demonstration; a
population's samples and check, calibrated IDM and GBIRL's intent run thousands of such lanes
for thousands of steps. In numpy every step is some thirty array operations, each a pass over
the lanes with its own call overhead; compiled, a lane's step is thirty floating-point
operations in registers.

The arithmetic is numpy's, in numpy's order, operation by operation
(:func:`persona_client.runtime.idm.idm_accel` and the step of
:func:`~service.irl.episode.simulate`): IEEE double operations are correctly rounded in both,
and without ``fastmath`` numba lets LLVM neither reorder nor fuse them, so every trajectory is
the numpy loop's bit for bit (tests/unit/irl/test_loop_kernel.py keeps that loop as the
reference). ``np.maximum`` and ``np.minimum`` propagate a NaN and ``np.fmax`` drops it; the
helpers below do the same, so a candidate that breaks down does so as before. The module is
imported on a loop's first use (numba's import and the cached machine code cost about a
second), not with the library.
"""

from __future__ import annotations

from typing import Any

from numba import njit


def jit(fn: Any) -> Any:
    """numba's compilation with numpy's error model (a division by zero gives inf or NaN, as
    np.errstate("ignore") did), cached on disk (next to this file, or in numba's user cache
    where that is read-only, e.g. a container's home) so that processes after the first load
    it instead of compiling; where neither can be written, compiled in each process instead of
    failing."""
    try:
        return njit(cache=True, error_model="numpy", nogil=True)(fn)
    except RuntimeError:  # numba: "cannot cache function ...: no locator available"
        return njit(cache=False, error_model="numpy", nogil=True)(fn)


# One select each, no branch. Equal operands give the second, as numpy's array loops do
# (np.maximum(0.0, -0.0) is -0.0), so even a zero's sign is numpy's.


@jit
def maximum(x: float, y: float) -> float:
    """np.maximum: a NaN on either side wins."""
    return x if (x > y) | (x != x) else y


@jit
def minimum(x: float, y: float) -> float:
    """np.minimum: a NaN on either side wins."""
    return x if (x < y) | (x != x) else y


@jit
def fmax(x: float, y: float) -> float:
    """np.fmax on arrays: a NaN on one side loses."""
    return x if (x > y) | (y != y) else y


@jit
def closed_loop_lanes(
    out_s: Any,  # (steps, lanes): each lane's gap at each step, written here
    out_v: Any,  # (steps, lanes) where any lane is delayed, else (0, lanes)
    s_start: Any,  # (lanes,) the observed state at each lane's start
    v_start: Any,
    v0: Any,  # (lanes,) IDM's parameters per lane
    T: Any,
    s0: Any,
    a: Any,
    b: Any,  # not read: two_sqrt_ab carries it (numpy's loop's signature)
    two_sqrt_ab: Any,  # 2 sqrt(ab), computed once per lane by numpy
    vl: Any,  # (steps, runs) the leader's recorded speed (what a lane perceives)
    vl_step: Any,  # (steps, runs) the leader's mean speed over each step (its motion)
    block: Any,  # (lanes,) each lane's run
    late: Any,  # (lanes,) each lane's reaction delay [steps]
    dt: Any,  # (lanes,)
    first_lane: Any,  # (steps,) lanes before it belong to runs that have ended
    max_accel: float,
    max_decel: float,
) -> None:
    """Every lane's closed loop, step by step (the lanes of runs that ended left out)."""
    steps, lanes = out_s.shape
    delayed = out_v.shape[0] > 0
    s = s_start.copy()
    v = v_start.copy()
    for k in range(steps):
        for i in range(first_lane[k], lanes):
            j = block[i]
            si, vi = s[i], v[i]
            out_s[k, i] = si
            if delayed:
                out_v[k, i] = vi
                seen = k - late[i]
                if seen < 0:
                    seen = 0
                gap, speed, leader = out_s[seen, i], out_v[seen, i], vl[seen, j]
            else:
                gap, speed, leader = si, vi, vl[k, j]
            # idm_accel, operation by operation
            dv = speed - leader
            sstar = s0[i] + maximum(0.0, speed * T[i] + speed * dv / two_sqrt_ab[i])
            ratio = speed / v0[i]
            square = ratio * ratio
            quartic = square * square
            gap_ratio = sstar / maximum(gap, 0.1)
            acc = a[i] * (1.0 - quartic - gap_ratio * gap_ratio)
            acc = minimum(maximum(acc, -max_decel), a[i])
            # the loop's own limits; fmax maps a NaN to full braking
            acc = minimum(fmax(acc, -max_decel), max_accel)
            vn = maximum(0.0, vi + acc * dt[i])
            s[i] = si + (vl_step[k, j] - 0.5 * (vi + vn)) * dt[i]
            v[i] = vn
