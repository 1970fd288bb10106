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
helpers below do the same, so a candidate that breaks down does so as before. (Only a NaN's
sign can differ: where two NaNs meet in one operation, x86 keeps the first operand's, and the
vectorised loops may order such operands otherwise than numpy; it takes a NaN state meeting an
infinite leader and a zero step, which no recorded episode gives, and the score is NaN either
way.) The module is
imported on a loop's first use (numba's import and the cached machine code cost about a
second), not with the library.
"""

from __future__ import annotations

from typing import Any

import numpy as np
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
def _segments(block: Any, late: Any) -> Any:
    """(start, end) of each run of consecutive lanes with the same run and delay: what one
    step of the loop advances together (the lanes of a run share its leader and delay)."""
    lanes = block.shape[0]
    bounds = np.empty((lanes, 2), np.int64)
    n = 0
    for i in range(lanes):
        if i == 0 or block[i] != block[i - 1] or late[i] != late[i - 1]:
            bounds[n, 0] = i
            n += 1
        bounds[n - 1, 1] = i + 1
    return bounds[:n]


@njit(inline="always", error_model="numpy")
def _lane_step(
    si: float,
    vi: float,
    gap: float,
    speed: float,
    leader: float,
    lead_step: float,
    v0: float,
    T: float,
    s0: float,
    a: float,
    two_sqrt_ab: float,
    dt: float,
    max_accel: float,
    max_decel: float,
) -> tuple[float, float]:
    """One lane's next (gap, speed) from its state (si, vi), the state it perceives (gap,
    speed, leader) and the leader's motion over the step: idm_accel and the step of
    ``simulate``, operation by operation."""
    dv = speed - leader
    sstar = s0 + maximum(0.0, speed * T + speed * dv / two_sqrt_ab)
    ratio = speed / v0
    square = ratio * ratio
    quartic = square * square
    gap_ratio = sstar / maximum(gap, 0.1)
    acc = a * (1.0 - quartic - gap_ratio * gap_ratio)
    acc = minimum(maximum(acc, -max_decel), a)
    # the loop's own limits; fmax maps a NaN to full braking
    acc = minimum(fmax(acc, -max_decel), max_accel)
    vn = maximum(0.0, vi + acc * dt)
    return si + (lead_step - 0.5 * (vi + vn)) * dt, vn


# Why the step is two loops of this shape: the state is read from one pair of arrays and
# written to another, every lane of a range shares its run's leader and delay, and neither loop
# branches, so no lane's step reads what another writes, the loop has no gather, and LLVM steps
# four lanes at once in AVX2 registers -- the same operations in the same order on each, so
# every lane's digits stay numpy's. Read and written in place, numba's index arithmetic hides
# that a lane only touches its own element; with a branch on a flag inside, LLVM does not
# unswitch it; either way the loop stays scalar (docs/benchmarks.md, "The loop's lanes
# vectorised").


@jit
def _step_present(
    out_s_k: Any, s: Any, v: Any, s_next: Any, v_next: Any, leader: float, lead_step: float,
    v0: Any, T: Any, s0: Any, a: Any, two_sqrt_ab: Any, dt: Any, lo: int, hi: int,
    max_accel: float, max_decel: float,
) -> None:  # fmt: skip
    """One step of lanes ``lo`` to ``hi`` (one run), perceiving the present state."""
    for i in range(lo, hi):
        si, vi = s[i], v[i]
        out_s_k[i] = si
        s_next[i], v_next[i] = _lane_step(
            si, vi, si, vi, leader, lead_step, v0[i], T[i], s0[i], a[i], two_sqrt_ab[i], dt[i],
            max_accel, max_decel,
        )  # fmt: skip


@jit
def _step_past(
    s: Any, v: Any, s_next: Any, v_next: Any, seen_s: Any, seen_v: Any, leader: float,
    lead_step: float, v0: Any, T: Any, s0: Any, a: Any, two_sqrt_ab: Any, dt: Any, lo: int,
    hi: int, max_accel: float, max_decel: float,
) -> None:  # fmt: skip
    """One step of lanes ``lo`` to ``hi`` (one run, one delay), perceiving an earlier step's
    state (``seen_s``, ``seen_v``). The caller records this step's state: two more arrays
    written here would need more runtime overlap checks than LLVM vectorises with."""
    for i in range(lo, hi):
        s_next[i], v_next[i] = _lane_step(
            s[i], v[i], seen_s[i], seen_v[i], leader, lead_step, v0[i], T[i], s0[i], a[i],
            two_sqrt_ab[i], dt[i], max_accel, max_decel,
        )  # fmt: skip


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
    # (steps,) lanes before it belong to runs that have ended; non-decreasing (a lane left out
    # once is never read again, so its state buffers may go stale)
    first_lane: Any,
    max_accel: float,
    max_decel: float,
) -> None:
    """Every lane's closed loop, step by step (the lanes of runs that ended left out): per
    step, each range of lanes of one run and one delay at once (:func:`_step_present`,
    :func:`_step_past`)."""
    steps, lanes = out_s.shape
    delayed = out_v.shape[0] > 0
    segments = _segments(block, late)
    s, v = s_start.copy(), v_start.copy()
    s_next, v_next = np.empty_like(s), np.empty_like(v)
    for k in range(steps):
        for g in range(segments.shape[0]):
            lo, hi = max(segments[g, 0], first_lane[k]), segments[g, 1]
            if hi <= lo:
                continue
            j = block[lo]
            seen = max(k - late[lo], 0) if delayed else k
            if seen == k:  # no delay, or not yet: the present state is perceived
                if delayed:  # recorded for the lanes that will perceive it later
                    out_v[k, lo:hi] = v[lo:hi]
                _step_present(
                    out_s[k], s, v, s_next, v_next, vl[k, j], vl_step[k, j], v0, T, s0, a,
                    two_sqrt_ab, dt, lo, hi, max_accel, max_decel,
                )  # fmt: skip
            else:
                out_s[k, lo:hi] = s[lo:hi]
                out_v[k, lo:hi] = v[lo:hi]
                _step_past(
                    s, v, s_next, v_next, out_s[seen], out_v[seen], vl[seen, j], vl_step[k, j],
                    v0, T, s0, a, two_sqrt_ab, dt, lo, hi, max_accel, max_decel,
                )  # fmt: skip
        s, s_next = s_next, s
        v, v_next = v_next, v


@jit
def krauss_lanes(
    sq: Any,  # (lanes,) each lane's sum of squared spacing errors, added to here
    v0: Any,  # (lanes,) Krauss's parameters per lane
    T: Any,
    s0: Any,
    a: Any,
    b: Any,
    bl: Any,
    gap: Any,  # (steps,) the observed gap (the first is every lane's start)
    speed0: float,  # the observed speed at the start
    vl: Any,  # (steps,) the leader's recorded speed (what a lane perceives)
    vl_step: Any,  # (steps,) the leader's mean speed over each step (its motion)
    dt: float,
    max_accel: float,
    max_decel: float,
) -> None:
    """One run of SUMO's Krauss (sigma 0) over many lanes, undelayed:
    :func:`persona_client.runtime.krauss.krauss_accel` and the step of ``simulate``,
    operation by operation (service.irl.krauss keeps numpy's loop as the reference). Steps
    outer and lanes inner, branch-free, so LLVM steps several lanes at once."""
    lanes = v0.shape[0]
    s = np.full(lanes, gap[0])
    v = np.full(lanes, speed0)
    for k in range(gap.shape[0]):
        obs, lead, seen = gap[k], vl_step[k], vl[k]
        for i in range(lanes):
            si, vi = s[i], v[i]
            err = si - obs
            sq[i] += err * err
            bi, tau = b[i], T[i]
            lead_b = maximum(bi, bl[i])
            vp = maximum(vi, 0.0)
            room = maximum(si - s0[i], 0.0) + seen * seen / (2.0 * lead_b)
            half_bt = 0.5 * bi * tau
            v1 = -half_bt + np.sqrt(maximum(half_bt * half_bt + bi * (2.0 * room - tau * vp), 0.0))
            follow = (v1 - vp) / tau
            stop = -vp * vp / (2.0 * maximum(room, 1e-9))
            safe = follow if room > 0.5 * vp * tau else stop
            acc = minimum(minimum((v0[i] - vp) / dt, a[i]), safe)
            acc = minimum(fmax(acc, -max_decel), max_accel)
            vn = maximum(0.0, vi + acc * dt)
            s[i] = si + (lead - 0.5 * (vi + vn)) * dt
            v[i] = vn
