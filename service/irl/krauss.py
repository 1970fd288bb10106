"""SUMO's Krauss model as GBIRL's other intent family: its closed-loop spacing errors, its
calibration, and the switch to it on overwhelming evidence.

GBIRL's intent is IDM. Measured on the two real files, Krauss calibrated the same way forecasts
real drivers no better than IDM, and choosing the family by its calibration error loses
(docs/benchmarks.md, "Another family than IDM as the intent"); but a driver who does drive as
Krauss does (SUMO's Krauss personas) is fitted ten times better by Krauss than by any IDM. So
GBIRL switches to Krauss only when Krauss's calibration error is a small fraction
(``GBIRLConfig.family.switch_ratio``) of its IDM intent's, which no fit on the real files
came near (docs/irl.md, "The intent's family").

The acceleration is the client runtime's (:func:`persona_client.runtime.krauss.krauss_accel`),
so a Krauss controller is fitted, scored and served with one formula. The search is the
intent's cross-entropy search over IDM's box for the five parameters Krauss shares with it and
a sixth, the leader's assumed braking.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from persona_client.runtime.krauss import KRAUSS_NAMES, krauss_accel

from .artifact import Controller
from .config import IDMConfig
from .episode import Episode, leader_step_speeds, restart_points
from .idm import HI, LO, compiled_loop_failed, compiled_loops_failed, cross_entropy_searches

LEADER_BRAKING_BOX = (1.0, 10.0)  # m/s^2: from a gentle brake to an emergency stop
KRAUSS_BOX = (np.append(LO, LEADER_BRAKING_BOX[0]), np.append(HI, LEADER_BRAKING_BOX[1]))
UNITS = ("m/s", "s", "m", "m/s^2", "m/s^2", "m/s^2")
# From how many lane-steps a run is stepped compiled (numba) rather than in numpy; a search's
# runs are hundreds of thousands of lane-steps each, a single controller's check a few thousand.
COMPILED_RUN_CELLS = 100_000


def numpy_run(
    p: np.ndarray,
    gap: np.ndarray,
    speed0: float,
    vl: np.ndarray,
    vl_step: np.ndarray,
    dt: float,
    max_accel: float,
    max_decel: float,
) -> np.ndarray:
    """Each candidate row of ``p``'s sum of squared spacing errors on one run: the reference
    for :func:`service.irl.loop_kernel.krauss_lanes`, one array operation at a time."""
    par = {k: p[:, i] for i, k in enumerate(KRAUSS_NAMES)}
    s, v = np.full(len(p), float(gap[0])), np.full(len(p), float(speed0))
    sq = np.zeros(len(p))
    with np.errstate(all="ignore"):
        for k in range(len(gap)):
            sq += (s - gap[k]) ** 2
            acc = krauss_accel(s, v, vl[k], par, dt)
            acc = np.minimum(np.fmax(acc, -max_decel), max_accel)  # a NaN brakes fully
            vn = np.maximum(0.0, v + acc * dt)
            s = s + (vl_step[k] - 0.5 * (v + vn)) * dt
            v = vn
    return sq


def _run(
    p: np.ndarray,
    gap: np.ndarray,
    speed0: float,
    vl: np.ndarray,
    vl_step: np.ndarray,
    dt: float,
    max_accel: float,
    max_decel: float,
) -> np.ndarray:
    """:func:`numpy_run`, compiled where the run is large and the compiled loops serve
    (a failure of one makes numpy's serve from then on, as for IDM's loop)."""
    if len(p) * len(gap) >= COMPILED_RUN_CELLS and not compiled_loops_failed():
        try:
            from .loop_kernel import krauss_lanes

            sq = np.zeros(len(p))
            cols = (np.ascontiguousarray(p[:, i], dtype=float) for i in range(len(KRAUSS_NAMES)))
            krauss_lanes(sq, *cols, gap, speed0, vl, vl_step, dt, max_accel, max_decel)
            return sq
        except Exception as exc:  # noqa: BLE001 - any failure of the compiler or its cache
            compiled_loop_failed("Krauss", exc)
    return numpy_run(p, gap, speed0, vl, vl_step, dt, max_accel, max_decel)


def krauss_spacing_errors(p: np.ndarray, episodes: Sequence[Episode], cfg: IDMConfig) -> np.ndarray:
    """Mean closed-loop spacing RMSPE of each candidate row of ``p`` (v0, T, s0, a, b, bl) over
    every run ``cfg``'s objective has (each episode from its start and its restarts), in the
    loop GBIRL's intent is calibrated in (the leader moving as ``cfg`` says, undelayed)."""
    p = np.asarray(p, float)
    err, runs = np.zeros(len(p)), 0
    for ep in episodes:
        gap, speed = np.asarray(ep.gap, float), np.asarray(ep.speed, float)
        vl = np.asarray(ep.leader_speed, float)
        lead = leader_step_speeds(vl, cfg.leader_motion)
        for q in restart_points(len(ep), ep.dt, cfg.restarts, cfg.restart_min_s):
            obs = np.ascontiguousarray(gap[q:])
            sq = _run(
                p, obs, float(speed[q]), np.ascontiguousarray(vl[q:]),
                np.ascontiguousarray(lead[q:]), float(ep.dt), float(cfg.max_accel),
                float(cfg.max_decel),
            )  # fmt: skip
            err += np.sqrt(sq / (obs**2).sum())
            runs += 1
    return err / max(runs, 1)


def calibrate_krauss(episodes: Sequence[Episode], cfg: IDMConfig) -> tuple[dict[str, float], float]:
    """The intent's cross-entropy search (its budget, seed and restarts) over Krauss's
    parameters, no prior: the best of the final population and its calibration error."""
    best, best_e = np.full(len(KRAUSS_NAMES), np.nan), np.inf
    for r in range(cfg.search_restarts):
        ((p, e),) = cross_entropy_searches(
            lambda ps: [krauss_spacing_errors(ps[0], episodes, cfg)],
            [np.random.default_rng(cfg.seed + r)],
            iterations=cfg.iterations,
            population=cfg.population,
            elite=cfg.elite,
            box=KRAUSS_BOX,
        )
        if e < best_e:
            best, best_e = p, e
    return dict(zip(KRAUSS_NAMES, map(float, best), strict=True)), float(best_e)


def parameter_row(params: dict[str, float]) -> np.ndarray:
    """One parameter set as the (1, 6) row :func:`krauss_spacing_errors` scores."""
    return np.array([[float(params[k]) for k in KRAUSS_NAMES]])


def krauss_controller(
    params: dict[str, float],
    step_s: float,
    limits: dict[str, float],
    meta: dict[str, Any] | None = None,
    algorithm: str = "gbirl",
) -> Controller:
    """A Krauss controller artifact driving with ``params`` (fitted at step ``step_s``)."""
    return Controller(
        algorithm=algorithm,
        kind="krauss",
        parameters={
            k: {"value": float(params[k]), "unit": u}
            for k, u in zip(KRAUSS_NAMES, UNITS, strict=True)
        },
        meta={**(meta or {}), "krauss": {"step_s": float(step_s)}},
        limits=dict(limits),
    )
