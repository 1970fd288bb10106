"""Real-data benchmark: GBIRL vs calibrated IDM, default IDM and behavioural cloning.

    python -m service.bench.realdata --data FILE.csv [--limit N] [--seed S] [--json]

Protocol of the reference script (tools/idm_reference.py): every episode is split at
m = int(0.7 n); each algorithm is fitted on the first part; on the second part the follower is
simulated in closed loop behind the recorded leader from the observed (v[m], s[m]); score =
spacing RMSPE, plus speed RMSE. All algorithms run in the same process on the same episodes.
``closed_loop_fn(controller, leader_speed, v0=, s0=, dt=) -> {"gap", "speed", ...}`` can be
swapped for a SUMO-backed closed loop.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from service.irl import Episode, closed_loop, fit, spacing_rmspe, speed_rmse

DEFAULT_ALGORITHMS = ("gbirl", "idm", "idm_default", "bc")
REPORT_NAME = {"idm": "idm_calibrated"}


def load_episodes(path: str) -> list[Episode]:
    """Episodes of a multi-driver car-following CSV (driver_id, episode_id, t, speed, gap, ...)."""
    import pandas as pd

    df = pd.read_csv(path)
    need = {"driver_id", "episode_id", "t", "speed", "gap", "leader_speed"}
    missing = need - set(df.columns)
    if missing:
        raise ValueError(f"{path}: missing columns {sorted(missing)}")
    eps = []
    for (drv, epi), g in df.groupby(["driver_id", "episode_id"], sort=False):
        cols = {c: g[c].to_numpy() for c in ("t", "speed", "gap", "leader_speed")}
        if "accel" in g:
            cols["accel"] = g["accel"].to_numpy()
        eps.append(Episode.from_columns(cols, name=str(epi), driver=str(drv)))
    return eps


def select(episodes: Sequence[Episode], limit: int | None, seed: int) -> list[Episode]:
    """All episodes in file order, or a reproducible random subset of ``limit`` (file order)."""
    if limit is None or limit >= len(episodes):
        return list(episodes)
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(len(episodes), size=limit, replace=False))
    return [episodes[i] for i in idx]


def reference_protocol(episodes: Sequence[Episode], seed: int = 0) -> dict[str, Any]:
    """The reference script's own IDM figures on these episodes, computed the way it does.

    The published protocol (tools/idm_reference.py): a cross-entropy search (25 x 192, 20
    elite) on the closed-loop spacing RMSPE of the first 70 %, the best of the final population,
    one random stream over the episodes in order. Reported next to Persona's calibrated IDM so
    that "at least as good as the reference" is checked in the same run, on the same episodes.
    """
    from service.irl.baselines.idm import HI, LO

    def sim(p: np.ndarray, v0: float, s0: float, vl: np.ndarray, dt: float) -> np.ndarray:
        vmax, T, smin, a, b = (p[:, i] for i in range(5))
        v, s = np.full(len(p), v0), np.full(len(p), s0)
        out = np.empty((len(p), len(vl)))
        for k in range(len(vl)):
            out[:, k] = s
            sstar = smin + np.maximum(0, v * T + v * (v - vl[k]) / (2 * np.sqrt(a * b)))
            acc = np.clip(a * (1 - (v / vmax) ** 4 - (sstar / np.maximum(s, 0.1)) ** 2), -9, a)
            vn = np.maximum(0, v + acc * dt)
            s = s + (vl[k] - 0.5 * (v + vn)) * dt
            v = vn
        return out

    def rmspe(simulated: np.ndarray, obs: np.ndarray) -> np.ndarray:
        return np.sqrt(((simulated - obs) ** 2).sum(-1) / (obs**2).sum())

    rng = np.random.default_rng(seed)
    calibrated, default = [], []
    for ep in episodes:
        v, s, vl, dt = ep.speed, ep.gap, ep.leader_speed, ep.dt
        m = int(0.7 * len(v))
        mu, sd = (LO + HI) / 2, (HI - LO) / 3
        for _ in range(25):
            p = np.clip(mu + sd * rng.standard_normal((192, 5)), LO, HI)
            err = rmspe(sim(p, v[0], s[0], vl[:m], dt), s[:m])
            elite = p[np.argsort(err)[:20]]
            mu, sd = elite.mean(0), elite.std(0) + 1e-3
        best = p[np.argmin(err)][None]
        calibrated.append(float(rmspe(sim(best, v[m], s[m], vl[m:], dt), s[m:])[0]))
        d = np.array([[33.3, 1.5, 2.0, 1.0, 1.5]])
        default.append(float(rmspe(sim(d, v[m], s[m], vl[m:], dt), s[m:])[0]))
    return {
        "closed_loop": "numpy (the reference's Euler loop)",
        "idm_calibrated_median_spacing_rmspe": float(np.median(calibrated)),
        "idm_default_median_spacing_rmspe": float(np.median(default)),
    }


def run(
    data: str,
    limit: int | None = None,
    seed: int = 0,
    algorithms: Sequence[str] = DEFAULT_ALGORITHMS,
    configs: dict[str, dict[str, Any]] | None = None,
    closed_loop_fn: Callable[..., dict[str, np.ndarray]] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    configs = configs or {}
    cl = closed_loop_fn or closed_loop
    eps = select(load_episodes(data), limit, seed)
    per: list[dict[str, Any]] = []
    secs: dict[str, list[float]] = {a: [] for a in algorithms}
    for i, ep in enumerate(eps):
        cal, val = ep.split(0.7)
        row: dict[str, Any] = {"episode": ep.name, "driver": ep.driver, "n": len(ep)}
        for alg in algorithms:
            cfg = {"seed": seed, **configs.get(alg, {})}
            t0 = time.perf_counter()
            res = fit(alg, [cal], cfg)
            secs[alg].append(time.perf_counter() - t0)
            sim = cl(res.controller, val.leader_speed, v0=val.speed[0], s0=val.gap[0], dt=val.dt)
            name = REPORT_NAME.get(alg, alg)
            row[name] = {
                "spacing_rmspe": spacing_rmspe(sim["gap"], val.gap),
                "speed_rmse": speed_rmse(sim["speed"], val.speed),
                "calibration_spacing_rmspe": res.metrics.get("calibration_spacing_rmspe"),
                "seconds": secs[alg][-1],
            }
        per.append(row)
        if progress:
            progress(
                f"[{i + 1}/{len(eps)}] {ep.name}: "
                + ", ".join(
                    f"{REPORT_NAME.get(a, a)} {row[REPORT_NAME.get(a, a)]['spacing_rmspe']:.3f}"
                    for a in algorithms
                )
            )
    summary = {}
    for alg in algorithms:
        name = REPORT_NAME.get(alg, alg)
        sp = [r[name]["spacing_rmspe"] for r in per]
        summary[name] = {
            "median_spacing_rmspe": float(np.median(sp)),
            "mean_spacing_rmspe": float(np.mean(sp)),
            "median_speed_rmse": float(np.median([r[name]["speed_rmse"] for r in per])),
            "seconds_per_episode": float(np.mean(secs[alg])),
        }
    out: dict[str, Any] = {
        "data": data.replace("\\", "/").rsplit("/", 1)[-1],
        "episodes": len(eps),
        "closed_loop": "numpy" if closed_loop_fn is None else getattr(cl, "__name__", "custom"),
        "protocol": "fit on first 70 %, closed loop on last 30 % from observed (v, s)",
        "seed": seed,
        "algorithms": summary,
        "per_episode": per,
    }
    if "gbirl" in algorithms and "idm" in algorithms:
        g = np.array([r["gbirl"]["spacing_rmspe"] for r in per])
        d = np.array([r["idm_calibrated"]["spacing_rmspe"] for r in per])
        out["gbirl_beats_idm_calibrated_fraction"] = float(np.mean(g < d))
    if "idm" in algorithms:
        out["reference_protocol"] = reference_protocol(eps)
        out["idm_calibrated_at_least_reference"] = bool(
            summary["idm_calibrated"]["median_spacing_rmspe"]
            <= out["reference_protocol"]["idm_calibrated_median_spacing_rmspe"]
        )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="GBIRL and baselines on real car-following data")
    ap.add_argument("--data", required=True)
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--algorithms", default=",".join(DEFAULT_ALGORITHMS))
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    res = run(
        a.data,
        limit=a.limit,
        seed=a.seed,
        algorithms=tuple(a.algorithms.split(",")),
        progress=lambda m: print(m, file=sys.stderr, flush=True),
    )
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        for k, v in res["algorithms"].items():
            print(
                f"{k:15s} median spacing RMSPE {v['median_spacing_rmspe']:.3f}"
                f"  speed RMSE {v['median_speed_rmse']:.3f}  {v['seconds_per_episode']:.1f} s/ep"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
