"""Real-data benchmark: GBIRL vs calibrated IDM, default IDM and behavioural cloning.

    persona bench realdata --data FILE.csv [--limit N] [--seed S] [--json]

Protocol of the reference script (tools/idm_reference.py): every episode is split at
m = int(0.7 n); each algorithm is fitted on the first part; on the second part the follower is
simulated in closed loop behind the recorded leader from the observed (v[m], s[m]); score =
spacing RMSPE, plus speed RMSE. All algorithms run in the same process on the same episodes.
``closed_loop_fn(controller, leader_speed, v0=, s0=, dt=) -> {"gap", "speed", ...}`` can be
swapped for a SUMO-backed closed loop.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np

from service.bench.population import GroupedPopulation
from service.bench.progress import BenchProgress
from service.irl import Episode, closed_loop, fit, spacing_rmspe, speed_rmse
from service.irl.config import IntentPrior
from service.irl.types import FitResult

T = TypeVar("T")
DEFAULT_ALGORITHMS = ("gbirl", "gbirl_solo", "idm", "idm_default", "bc")
REPORT_NAME = {"idm": "idm_calibrated"}
REFERENCE = REPORT_NAME["idm"]  # what GBIRL is compared with, episode by episode
PAIRED = f"paired_with_{REFERENCE}"
# "gbirl" is GBIRL with a population model under the grouped protocol, "gbirl_solo" without.
FITTED_AS = {"gbirl_solo": "gbirl"}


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


def select(episodes: Sequence[T], limit: int | None, seed: int) -> list[T]:
    """All episodes in file order, or a reproducible random subset of ``limit`` (file order);
    the same subset for the file's episodes and for the service's demonstrations of them."""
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
    from service.irl.baselines.idm import IDM_DEFAULT, NAMES, cross_entropy_search
    from service.irl.baselines.idm import idm_spacing_errors as errors

    # IDM's own clip at a <= 4 m/s^2 is the reference's only upper limit; 9 m/s^2 its braking.
    limits = (4.0, 9.0)
    default = np.array([[IDM_DEFAULT[k] for k in NAMES]])
    rng = np.random.default_rng(seed)  # one stream over the episodes in order, as the script
    calibrated, defaults = [], []
    for ep in episodes:
        cal, val = ep.split(0.7)
        best, _ = cross_entropy_search(
            functools.partial(
                errors, episodes=[cal], max_accel=4.0, max_decel=9.0, leader_motion="held"
            ),
            rng,
            iterations=25,
            population=192,
            elite=20,
        )
        calibrated.append(float(errors(best[None], [val], *limits, leader_motion="held")[0]))
        defaults.append(float(errors(default, [val], *limits, leader_motion="held")[0]))
    return {
        "closed_loop": "numpy (the reference's loop: leader held over each step)",
        "idm_calibrated_median_spacing_rmspe": float(np.median(calibrated)),
        "idm_default_median_spacing_rmspe": float(np.median(defaults)),
    }


def family_fields(res: FitResult) -> dict[str, Any]:
    """What form a fit's controller took and, for GBIRL, how near it came to Krauss (its
    calibration error over the IDM intent's; the switch is below the config's ratio)."""
    out: dict[str, Any] = {"controller_kind": res.controller.kind}
    if "krauss_to_intent" in res.metrics:
        out["krauss_to_intent"] = float(res.metrics["krauss_to_intent"])
    return out


def family_summary(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """How many of ``rows`` (:func:`family_fields`) became Krauss, and the lowest ratio."""
    ratios = [r["krauss_to_intent"] for r in rows if "krauss_to_intent" in r]
    if not ratios:
        return {}
    return {
        "krauss_controllers": sum(r.get("controller_kind") == "krauss" for r in rows),
        "lowest_krauss_to_intent": float(min(ratios)),
    }


def add_reference(result: dict[str, Any], episodes: Sequence[Episode]) -> None:
    """Add the reference protocol's figures and whether our calibrated IDM is at least as good."""
    reference = reference_protocol(episodes)
    result["reference_protocol"] = reference
    result["idm_calibrated_at_least_reference"] = bool(
        result["algorithms"]["idm_calibrated"]["median_spacing_rmspe"]
        <= reference["idm_calibrated_median_spacing_rmspe"]
    )


def run(
    data: str,
    limit: int | None = None,
    seed: int = 0,
    algorithms: Sequence[str] = DEFAULT_ALGORITHMS,
    configs: dict[str, dict[str, Any]] | None = None,
    closed_loop_fn: Callable[..., dict[str, np.ndarray]] | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """The protocol on ``data``; with ``progress``, episode i of n and the time left on stderr."""
    configs = configs or {}
    cl = closed_loop_fn or closed_loop
    eps = select(load_episodes(data), limit, seed)
    grouped = None
    if "gbirl" in algorithms:
        samples = BenchProgress("population sample", len(eps)) if progress else None
        grouped = GroupedPopulation(eps, seed=seed, progress=samples)
    report = BenchProgress("episode", len(eps)) if progress else None
    per: list[dict[str, Any]] = []
    secs: dict[str, list[float]] = {a: [] for a in algorithms}
    for i, ep in enumerate(eps):
        cal, val = ep.split(0.7)
        row: dict[str, Any] = {"episode": ep.name, "driver": ep.driver, "n": len(ep)}
        for alg in algorithms:
            cfg = {"seed": seed, **configs.get(alg, {})}
            if alg == "gbirl" and grouped is not None:
                cfg = with_intent_prior(cfg, grouped.intent_prior(i))
            t0 = time.perf_counter()
            res = fit(FITTED_AS.get(alg, alg), [cal], cfg)
            secs[alg].append(time.perf_counter() - t0)
            sim = cl(res.controller, val.leader_speed, v0=val.speed[0], s0=val.gap[0], dt=val.dt)
            name = REPORT_NAME.get(alg, alg)
            row[name] = {
                "spacing_rmspe": spacing_rmspe(sim["gap"], val.gap),
                "speed_rmse": speed_rmse(sim["speed"], val.speed),
                "calibration_spacing_rmspe": res.metrics.get("calibration_spacing_rmspe"),
                "seconds": secs[alg][-1],
                **family_fields(res),
            }
        per.append(row)
        if report:
            report.step(
                f"{ep.name}: "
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
            **family_summary([r[name] for r in per]),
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
    if "idm" in algorithms:
        add_paired(out, per, list(summary))
    if grouped is not None:
        out["population"] = grouped.describe()
    if "idm" in algorithms:
        add_reference(out, eps)
    return out


def paired_with_reference(
    per: Sequence[dict[str, Any]], names: Sequence[str], reference: str = REFERENCE
) -> dict[str, dict[str, Any]]:
    """Each algorithm against ``reference`` episode by episode (rows holding both): how many
    episodes it is better and worse on, the ratio of the two medians, and the median and mean
    of the per-episode log ratios. The ratio of medians compares two different episodes' scores
    when the median episode differs; the median log ratio compares each episode with itself,
    which one unusual episode near the median does not swing."""
    out: dict[str, dict[str, Any]] = {}
    for name in names:
        rows = [r for r in per if name in r and reference in r]
        if name == reference or not rows:
            continue
        ours = np.array([r[name]["spacing_rmspe"] for r in rows], float)
        ref = np.array([r[reference]["spacing_rmspe"] for r in rows], float)
        log_ratio = np.log(np.maximum(ours, 1e-12) / np.maximum(ref, 1e-12))
        out[name] = {
            "episodes": len(rows),
            "better": int(np.sum(ours < ref)),
            "worse": int(np.sum(ours > ref)),
            "ratio_of_medians": float(np.median(ours) / np.median(ref)),
            "median_log_ratio": float(np.median(log_ratio)),
            "mean_log_ratio": float(np.mean(log_ratio)),
        }
    return out


def add_paired(result: dict[str, Any], per: Sequence[dict[str, Any]], names: Sequence[str]) -> None:
    """``result``'s episode-by-episode comparison with the reference, and GBIRL's share of
    episodes better than it (``gbirl_beats_idm_calibrated_fraction``), if GBIRL ran."""
    paired = paired_with_reference(per, names)
    if "gbirl" in paired:
        result["gbirl_beats_idm_calibrated_fraction"] = (
            paired["gbirl"]["better"] / paired["gbirl"]["episodes"]
        )
    result[PAIRED] = paired


def with_intent_prior(cfg: dict[str, Any], prior: IntentPrior) -> dict[str, Any]:
    """A GBIRL config dict with ``prior`` on its intent."""
    return {**cfg, "reward": {**cfg.get("reward", {}), "intent_prior": prior.model_dump()}}
