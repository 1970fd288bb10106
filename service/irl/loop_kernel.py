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
def _idm_accel(
    gap: float, speed: float, leader: float, v0: float, T: float, s0: float, a: float,
    two_sqrt_ab: float, max_decel: float,
) -> float:  # fmt: skip
    """:func:`persona_client.runtime.idm.idm_accel` of one lane, operation by operation."""
    dv = speed - leader
    sstar = s0 + maximum(0.0, speed * T + speed * dv / two_sqrt_ab)
    ratio = speed / v0
    square = ratio * ratio
    quartic = square * square
    gap_ratio = sstar / maximum(gap, 0.1)
    return minimum(maximum(a * (1.0 - quartic - gap_ratio * gap_ratio), -max_decel), a)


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
    acc = _idm_accel(gap, speed, leader, v0, T, s0, a, two_sqrt_ab, max_decel)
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


@njit(inline="always", error_model="numpy")
def _monomials(za: Any, idx: Any, M: Any) -> None:
    """Each term's state monomial into ``M``: its factors of [1, z] multiplied in order (the
    runtime's gather and product over at most two factors)."""
    for t in range(idx.shape[0]):
        m = za[idx[t, 0]]
        if idx.shape[1] == 2:
            m = m * za[idx[t, 1]]
        M[t] = m


@njit(inline="always", error_model="numpy")
def _selected_sum(M: Any, w: Any, terms: Any, coef: Any) -> float:
    """``selected_sums`` of one lane: each selected term's monomial times its weight times its
    selector, summed in the terms' order."""
    acc = 0.0
    for n in range(terms.shape[0]):
        term = M[terms[n]] * w[terms[n]] * coef[n]
        acc = term if n == 0 else acc + term
    return acc


@njit(inline="always", error_model="numpy")
def _vertex(g0: float, a0: float, box: Any) -> tuple[float, float, float]:
    """argmin_one_control of one lane (box: lo, hi, lo^2, hi^2, floor, ...): the floored
    curvature, the unclipped vertex and the minimiser (the vertex clipped to the box, or the
    better bound of a concave parabola)."""
    lo, hi, lo_sq, hi_sq, floor = box[0], box[1], box[2], box[3], box[4]
    a_f = maximum(a0, floor)
    r = -g0 / a_f
    if a0 >= -floor:
        return a_f, r, minimum(maximum(r, lo), hi)
    return a_f, r, (lo if g0 * lo + 0.5 * a0 * lo_sq <= g0 * hi + 0.5 * a0 * hi_sq else hi)


@njit(inline="always", error_model="numpy")
def _collision_filter(
    u: float, gap: float, speed: float, leader: float, safety: Any
) -> tuple[float, float, float, float]:
    """safety_cap of one lane (safety: min_gap, urgent_decel; empty: none): the filtered
    action, and its closing speed, room and needed braking."""
    closing = room = need = 0.0
    if safety.shape[0] > 0:
        closing = maximum(speed - leader, 0.0)
        room = maximum(gap - safety[0], 0.05)
        need = closing * closing / (2 * room)
        if need > safety[1]:
            u = minimum(u, -need)
        if gap < safety[0]:
            u = minimum(u, -closing / 0.5)
    return u, closing, room, need


@jit
def qpolicy_lanes(
    out_s: Any,  # (steps, lanes) written here: each lane's gap, speed and acceleration
    out_v: Any,
    out_a: Any,
    s_start: Any,  # (lanes,) each lane's start: gap, speed, the acceleration just before
    v_start: Any,
    a_start: Any,
    leader: Any,  # (steps, lanes) the leader's recorded speed (what a lane perceives)
    leader_step: Any,  # (steps, lanes) the leader's mean speed over each step (its motion)
    dt: float,
    max_accel: float,  # the loop's own limits
    max_decel: float,
    delay: int,  # the reaction delay [steps]: a lane perceives its state that long ago
    feature: int,  # the state transform: 0 identity, 1 car_inv_gap, 2 car_idm_intent
    intent: Any,  # (6,) car_idm_intent's v0, T, s0, a, 2 sqrt(ab), max_decel
    x_mean: Any,  # (features,) the standardizer
    x_scale: Any,
    W: Any,  # (weights, p) Q's weights; lane i uses row w_row[i]
    w_row: Any,
    idx: Any,  # (p, D) each term's factors in [1, z]
    terms_g: Any,  # the terms linear in the control, and their selectors
    coef_g: Any,
    terms_h: Any,  # the terms quadratic in it, and theirs
    coef_h: Any,
    box: Any,  # (6,) lo, hi, lo^2, hi^2 (standardized), the curvature floor, u_scale
    safety: Any,  # () or (2,): the collision filter's min_gap and urgent_decel
    act: Any,  # () or (5,): a controller's act_batch: free-road s0, T, speed; its limits
    blend_w: Any,  # () or (lanes,): each lane's weight of the policy against an IDM
    blend: Any,  # (6,) that IDM's v0, T, s0, a, 2 sqrt(ab), max_decel
) -> None:
    """GBIRL's Q-policy in closed loop behind recorded leaders, many lanes at once: the
    numpy loop of :func:`service.irl.episode.simulate_runs` around the policy of
    :func:`service.irl.gbirl.scoring.qpolicy_batch` (``act`` empty) or around a controller's
    ``act_batch`` blended with an IDM (:func:`~service.irl.gbirl.scoring.blend_policy`),
    operation by operation (tests/unit/irl/test_policy_kernel.py compares every lane with the
    numpy loop bit for bit). One control; Q's coefficients are ``selected_sums``'s."""
    steps, lanes = out_s.shape
    nf = x_mean.shape[0]
    za = np.empty(nf + 1)
    za[0] = 1.0
    f, M = np.empty(nf), np.empty(idx.shape[0])
    s, v, ap = s_start.copy(), v_start.copy(), a_start.copy()
    for k in range(steps):
        seen = max(k - delay, 0)
        for i in range(lanes):
            si, vi, api = s[i], v[i], ap[i]
            out_s[k, i], out_v[k, i], out_a[k, i] = si, vi, api  # out_a: ap until overwritten
            if seen == k:
                ps, pv, pap = si, vi, api
            else:  # out_a[seen] holds that step's perceived previous acceleration
                ps, pv, pap = out_s[seen, i], out_v[seen, i], out_a[seen, i]
            pvl = leader[seen, i]
            xs, xv, xvl = ps, pv, pvl
            if act.shape[0] > 0:  # act_batch: no negative speed, a virtual leader if none
                xv = maximum(pv, 0.0)
                if not (np.isfinite(ps) and np.isfinite(pvl)):
                    xs = act[0] + act[1] * xv
                    xvl = act[2]
            if feature == 0:
                f[0], f[1], f[2], f[3] = xs, xv, xvl, pap
            elif feature == 1:
                f[0], f[1], f[2], f[3], f[4] = xs, 1.0 / maximum(xs, 1.5), xv, xvl - xv, pap
            else:
                f[0] = _idm_accel(
                    xs, xv, xvl, intent[0], intent[1], intent[2], intent[3], intent[4], intent[5]
                )
                f[1], f[2], f[3] = xv, xvl - xv, pap
            for c in range(nf):
                za[c + 1] = (f[c] - x_mean[c]) / x_scale[c]
            w = W[w_row[i]]
            _monomials(za, idx, M)
            g0 = _selected_sum(M, w, terms_g, coef_g)
            a0 = _selected_sum(M, w, terms_h, coef_h)
            u = _vertex(g0, a0, box)[2] * box[5]
            u = _collision_filter(u, xs, xv, xvl, safety)[0]
            if act.shape[0] > 0:
                u = minimum(maximum(u, -act[3]), act[4])
            if blend_w.shape[0] > 0:
                wi = blend_w[i]
                u = wi * u + (1.0 - wi) * _idm_accel(
                    ps, pv, pvl, blend[0], blend[1], blend[2], blend[3], blend[4], blend[5]
                )
            acc = minimum(fmax(u, -max_decel), max_accel)
            vn = maximum(0.0, vi + acc * dt)
            acc = (vn - vi) / dt
            s[i] = si + (leader_step[k, i] - 0.5 * (vi + vn)) * dt
            v[i] = vn
            ap[i] = acc
    # out_a[k] held step k's previous acceleration (what a delayed lane perceives); the loop's
    # own output is each step's acceleration: the next step's previous one
    for k in range(steps - 1):
        out_a[k] = out_a[k + 1]
    out_a[steps - 1] = ap


# GBIRL's outer loss: the policy's closed loop over windows and its reverse pass
# (service.irl.gbirl.adjoint.RolloutSpacing), compiled. The reverse pass recomputes each step's
# forward quantities from the recorded states instead of reading a tape: the same operations
# on the same numbers give the same digits.


@njit(inline="always", error_model="numpy")
def _min_shares(x: float, y: float) -> tuple[float, float]:
    """adjoint._min_grads of one lane: the gradient's shares of minimum(x, y) (halves at a
    tie), as numpy computes them."""
    gx = (1.0 if x < y else 0.0) + 0.5 * (1.0 if x == y else 0.0)
    return gx, 1.0 - gx


@njit(inline="always", error_model="numpy")
def _spacing_policy(
    xs: float, xv: float, xvl: float, xap: float, w: Any, feature: int, intent: Any, x_mean: Any,
    x_scale: Any, idx: Any, terms_g: Any, coef_g: Any, terms_h: Any, coef_h: Any, box: Any,
    safety: Any, max_accel: float, max_decel: float, f: Any, za: Any, M: Any,
) -> tuple[float, float, float, float, float, float, float, float, float, float, float,
           float, float, float]:  # fmt: skip
    """One lane's policy as RolloutSpacing's forward pass computes it, from the perceived
    state: fills the features ``f``, ``za`` = [1, z] and the monomials ``M``; returns the
    intent's intermediates (s_in, s*, the clamped gap, IDM's raw acceleration), g0, a0, the
    floored curvature, the vertex, the unclipped and filtered actions, the filter's closing
    speed, room and need, and the action after the loop's limits."""
    s_in = sstar = sc = raw = 0.0
    if feature == 0:
        f[0], f[1], f[2], f[3] = xs, xv, xvl, xap
    elif feature == 1:
        f[0], f[1], f[2], f[3], f[4] = xs, 1.0 / maximum(xs, 1.5), xv, xvl - xv, xap
    else:
        v0, T, s0, a, c, cap = intent[0], intent[1], intent[2], intent[3], intent[4], intent[5]
        s_in = xv * T + xv * (xv - xvl) / c
        sstar = s0 + maximum(s_in, 0.0)
        sc = maximum(xs, 0.1)
        ratio = sstar / sc
        raw = a * (1.0 - (xv / v0) ** 4.0 - ratio * ratio)
        f[0], f[1], f[2], f[3] = minimum(maximum(raw, -cap), a), xv, xvl - xv, xap
    for c in range(x_mean.shape[0]):
        za[c + 1] = (f[c] - x_mean[c]) / x_scale[c]
    _monomials(za, idx, M)
    g0 = _selected_sum(M, w, terms_g, coef_g)
    a0 = _selected_sum(M, w, terms_h, coef_h)
    a_f, r, v_star = _vertex(g0, a0, box)
    u_c = v_star * box[5]
    u_s, closing, room, need = _collision_filter(u_c, xs, xv, xvl, safety)
    u = minimum(maximum(u_s, -max_decel), max_accel)
    return s_in, sstar, sc, raw, g0, a0, a_f, r, u_c, u_s, closing, room, need, u


@jit
def spacing_forward(
    S: Any,  # (L + 1, lanes) each lane's gap, speed and acceleration; row 0 set by the caller
    V: Any,
    A: Any,
    vl: Any,  # (lanes, L) the leader's recorded speed in each lane's window
    vl_step: Any,  # (lanes, L) its mean over each step
    W: Any,  # (lanes, p) each lane's weights
    feature: int,
    intent: Any,  # (6,) car_idm_intent's v0, T, s0, a, 2 sqrt(ab), max_decel
    x_mean: Any,
    x_scale: Any,
    idx: Any,
    terms_g: Any,
    coef_g: Any,
    terms_h: Any,
    coef_h: Any,
    box: Any,  # (6,) lo, hi, lo^2, hi^2, curvature floor, u_scale
    safety: Any,  # () or (2,) min_gap, urgent_decel
    dt: float,
    max_accel: float,
    max_decel: float,
    delay: int,
) -> None:
    """RolloutSpacing's forward pass over every lane's window."""
    L, lanes = S.shape[0] - 1, S.shape[1]
    nf = x_mean.shape[0]
    f, za, M = np.empty(nf), np.empty(nf + 1), np.empty(idx.shape[0])
    za[0] = 1.0
    for k in range(L):
        j = max(k - delay, 0)
        for i in range(lanes):
            out = _spacing_policy(
                S[j, i], V[j, i], vl[i, j], A[j, i], W[i], feature, intent, x_mean, x_scale, idx,
                terms_g, coef_g, terms_h, coef_h, box, safety, max_accel, max_decel, f, za, M,
            )  # fmt: skip
            vk = V[k, i]
            vn = maximum(vk + out[13] * dt, 0.0)
            A[k + 1, i] = (vn - vk) / dt
            S[k + 1, i] = S[k, i] + (vl_step[i, k] - 0.5 * (vk + vn)) * dt
            V[k + 1, i] = vn


@jit
def spacing_reverse(
    gW: Any,  # (K, p) each W's gradient, written here
    block: int,  # lanes per W (W k's lanes are k * block ... (k + 1) * block - 1)
    Sb: Any,  # (L + 1, lanes) the loss's gradient in each gap (set by the caller), then the
    Vb: Any,  # adjoints, accumulated here; Vb and Ab start at zero
    Ab: Any,
    S: Any,  # the forward pass's states
    V: Any,
    A: Any,
    vl: Any,
    W: Any,
    feature: int,
    intent: Any,
    x_mean: Any,
    x_scale: Any,
    idx: Any,
    sel_g: Any,  # (p,) every term's selectors (the reverse pass multiplies them all)
    sel_h: Any,
    terms_g: Any,
    coef_g: Any,
    terms_h: Any,
    coef_h: Any,
    col_start: Any,  # (features + 2,) CSR of the factors' slots t * D + d per coordinate of z
    col_slot: Any,
    box: Any,
    safety: Any,
    dt: float,
    max_accel: float,
    max_decel: float,
    delay: int,
) -> None:
    """RolloutSpacing._reverse over every lane, operation by operation."""
    L, lanes = S.shape[0] - 1, S.shape[1]
    p, D = idx.shape
    nf = x_mean.shape[0]
    f, za, M = np.empty(nf), np.empty(nf + 1), np.empty(p)
    za[0] = 1.0
    total, mwb, flat, fb = np.empty(p), np.empty(p), np.empty(p * D), np.empty(nf)
    lo, hi, floor, u_scale = box[0], box[1], box[4], box[5]
    has_safety = safety.shape[0] > 0
    for k in range(L - 1, -1, -1):
        j = max(k - delay, 0)
        for i in range(lanes):
            xs, xv, xvl = S[j, i], V[j, i], vl[i, j]
            w = W[i]
            (s_in, sstar, sc, raw, g0, a0, a_f, r, u_c, u_s, closing, room, need, u) = (
                _spacing_policy(
                    xs, xv, xvl, A[j, i], w, feature, intent, x_mean, x_scale, idx, terms_g,
                    coef_g, terms_h, coef_h, box, safety, max_accel, max_decel, f, za, M,
                )
            )  # fmt: skip
            t = V[k, i] + u * dt
            sb1, vb1, ab1 = Sb[k + 1, i], Vb[k + 1, i], Ab[k + 1, i]
            Sb[k, i] = Sb[k, i] + sb1
            vnb = -0.5 * dt * sb1 + vb1 + ab1 / dt
            tb = vnb * (1.0 if t >= 0.0 else 0.0)
            Vb[k, i] = Vb[k, i] + (-0.5 * dt * sb1 - ab1 / dt + tb)
            inside_box = (u_s >= -max_decel) & (u_s <= max_accel)
            usb = tb * dt * (1.0 if inside_box else 0.0)
            xsb = 0.0
            xvb = 0.0
            if has_safety:
                urgent = 1.0 if need > safety[1] else 0.0
                inside = 1.0 if xs < safety[0] else 0.0
                capped = minimum(u_c, -need) if urgent == 1.0 else u_c
                to_capped, to_bound = _min_shares(capped, -closing / 0.5)
                cappedb = usb * (to_capped if inside == 1.0 else 1.0)
                closingb = -(usb * inside * to_bound) / 0.5
                to_u, to_need = _min_shares(u_c, -need)
                ucb = cappedb * (to_u if urgent == 1.0 else 1.0)
                needb = -cappedb * urgent * to_need
                closingb = closingb + needb * closing / room
                roomb = -needb * (closing * closing) / (2 * (room * room))
                xsb = xsb + roomb * (1.0 if xs - safety[0] >= 0.05 else 0.0)
                xvb = xvb + closingb * (1.0 if xv - xvl >= 0.0 else 0.0)
            else:
                ucb = usb
            lo_share = _min_shares(r, lo)[1]
            hi_share = _min_shares(maximum(r, lo), hi)[0]
            convex = 1.0 if a0 >= -floor else 0.0
            rb = ucb * u_scale * convex * lo_share * hi_share
            g0b = -rb / a_f
            a0b = rb * g0 / (a_f * a_f) * (1.0 if a0 >= floor else 0.0)
            first = i % block == 0
            for q in range(p):
                mwb[q] = g0b * sel_g[q] + a0b * sel_h[q]
                part = mwb[q] * M[q]
                total[q] = part if first else total[q] + part
                mb = mwb[q] * w[q]
                if D == 2:
                    flat[q * 2] = mb * za[idx[q, 1]]
                    flat[q * 2 + 1] = mb * za[idx[q, 0]]
                else:
                    flat[q] = mb * 1.0
            if i % block == block - 1:
                kw = i // block
                for q in range(p):
                    gW[kw, q] = gW[kw, q] + total[q]
            for c in range(nf):
                acc = 0.0
                for n in range(col_start[c + 1], col_start[c + 2]):
                    acc = flat[col_slot[n]] if n == col_start[c + 1] else acc + flat[col_slot[n]]
                fb[c] = acc / x_scale[c]
            if feature == 0:
                sb, vb, apb = fb[0], fb[1], fb[3]
            elif feature == 1:
                m = maximum(xs, 1.5)
                sb = fb[0] - fb[1] / (m * m) * (1.0 if xs >= 1.5 else 0.0)
                vb, apb = fb[2] - fb[3], fb[4]
            else:
                v0, T, a, c, cap = intent[0], intent[1], intent[3], intent[4], intent[5]
                rawb = fb[0] * (1.0 if (raw >= -cap) & (raw <= a) else 0.0)
                vb = rawb * a * (-4.0 * (xv / v0) ** 3.0 / v0)
                ratio = sstar / sc
                sstarb = rawb * a * (-2.0 * ratio / sc)
                scb = rawb * a * (2.0 * (ratio * ratio) / sc)
                sb = scb * (1.0 if xs >= 0.1 else 0.0)
                s_inb = sstarb * (1.0 if s_in >= 0.0 else 0.0)
                vb = vb + s_inb * (T + (2 * xv - xvl) / c)
                vb, apb = vb + fb[1] - fb[2], fb[3]
            Sb[j, i] = Sb[j, i] + (sb + xsb)
            Vb[j, i] = Vb[j, i] + (vb + xvb)
            Ab[j, i] = Ab[j, i] + apb
