"""``persona bench realdata --via-service``: the real-data protocol through the product.

The multi-driver CSV is imported into a ``persona serve`` on loopback (one driver per
``driver_id``, one demonstration per episode). Every (episode, algorithm) becomes a
``train`` job on the first 70 % of the episode (``train_fraction``), and every episode an
``evaluate`` job that drives all its controllers in SUMO's ``leader_replay`` behind the
recorded leader on the last 30 %, from the observed state. The jobs fan out over the
service's executor: local worker processes, or Ray with ``--executor ray``.

``--cross-episode`` adds the protocol for drivers recorded in several runs (OpenACC): for
each run of a driver, train on the driver's episodes of the other runs and score on the
held-out run's episodes.
"""

from __future__ import annotations

import contextlib
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from service.bench.local_service import LocalService
from service.bench.population import FOLDS, PROTOCOL, checked_folds
from service.bench.progress import BenchProgress
from service.bench.realdata import (
    DEFAULT_ALGORITHMS,
    FITTED_AS,
    PAIRED,
    REPORT_NAME,
    add_paired,
    add_reference,
    load_episodes,
    paired_with_reference,
    select,
)
from service.irl.population import MIN_DRIVERS

SPLIT = 0.7
PAIR_KEYS = ("spacing_rmspe", "speed_rmse", "accel_ks", "jerk_ks", "min_ttc_s", "collision")


def _run_of(episode_id: str) -> str:
    # OpenACC episode ids are "<run>-<vehicle>-<piece>", e.g. handling_part22-3-0.
    return episode_id.split("-", 1)[0]


def _wait_all(
    client: Any,
    jobs: list[dict[str, Any]],
    timeout: float,
    report: BenchProgress | None = None,
) -> list[dict[str, Any]]:
    done = []
    for j in jobs:
        done.append(client.wait_job(j["id"], timeout=timeout))
        if report is not None:
            report.step(f"{done[-1]['kind']} {done[-1]['status']}")
    failed = [j for j in done if j["status"] != "succeeded"]
    if failed:
        raise RuntimeError(f"{len(failed)} job(s) failed, first: {failed[0].get('error')}")
    return done


def _summary(per: list[dict[str, Any]], names: list[str]) -> dict[str, Any]:
    out = {}
    for name in names:
        rows = [r[name] for r in per if name in r]
        out[name] = {
            "median_spacing_rmspe": float(np.median([r["spacing_rmspe"] for r in rows])),
            "mean_spacing_rmspe": float(np.mean([r["spacing_rmspe"] for r in rows])),
            "median_speed_rmse": float(np.median([r["speed_rmse"] for r in rows])),
            "collisions": int(sum(r["collision"] for r in rows)),
        }
    return out


def _service_env(
    executor: str, workers: int | None, ray_address: str | None, timeout: float
) -> dict[str, str]:
    """The loopback service's settings: quotas out of the way of a benchmark's many jobs."""
    env = {
        "PERSONA_EXECUTOR": executor,
        "PERSONA_MAX_QUEUED_JOBS_PER_ACCOUNT": "100000",
        "PERSONA_MAX_RUNNING_JOBS_PER_ACCOUNT": "64",
        "PERSONA_MAX_ACTIVE_JOBS_PER_ACCOUNT": "100000",
        "PERSONA_JOB_TIMEOUT_S": str(timeout),
        # a fold's population model is learned from the other folds' drivers only
        "PERSONA_POPULATION_MIN_DRIVERS": str(MIN_DRIVERS),
    }
    if workers:
        env["PERSONA_WORKERS"] = str(workers)
    if executor == "ray":
        if not ray_address:
            raise ValueError("--executor ray needs --ray-address (or PERSONA_RAY_ADDRESS)")
        env["PERSONA_RAY_ADDRESS"] = ray_address
    return env


def _fold_populations(
    client: Any, drivers: list[Any], seed: int, timeout: float
) -> tuple[dict[str, str], dict[str, Any]]:
    """The grouped protocol in the service: one population job per fold, of the other folds'
    drivers; per driver id, the population model that never saw that driver."""
    fold_of = checked_folds([d.name for d in drivers], FOLDS, seed)
    folds = sorted(set(fold_of.values()))  # fewer drivers than folds: some folds are empty
    others = {k: [d.id for d in drivers if fold_of[d.name] != k] for k in folds}
    jobs = [
        client.create_job({"kind": "population", "name": f"fold{k}", "driver_ids": others[k]})
        for k in folds
    ]
    done = _wait_all(client, jobs, timeout)
    model_of_fold = {k: j["result"]["population_id"] for k, j in zip(folds, done, strict=True)}
    described = {"protocol": PROTOCOL, "folds": FOLDS, "seed": seed, "drivers": len(drivers)}
    return {d.id: model_of_fold[fold_of[d.name]] for d in drivers}, described


def _train_body(
    driver_id: str,
    demo_ids: list[str],
    algorithm: str,
    seed: int,
    populations: dict[str, str],
    **extra: Any,
) -> dict[str, Any]:
    """A train job's body; "gbirl" with the driver's fold population, "gbirl_solo" without."""
    body = {
        "kind": "train",
        "driver_id": driver_id,
        "demonstration_ids": demo_ids,
        "algorithm": FITTED_AS.get(algorithm, algorithm),
        "config": {"seed": seed},
        **extra,
    }
    if algorithm == "gbirl" and driver_id in populations:
        body["population"] = populations[driver_id]
    return body


def _train_all(
    client: Any,
    episodes: list[tuple[Any, Any]],
    algorithms: tuple[str, ...],
    seed: int,
    timeout: float,
    report: BenchProgress | None,
    populations: dict[str, str],
) -> dict[tuple[str, str], str]:
    """One train job per (episode, algorithm) on its first 70 %; the controller ids."""
    keys, jobs = [], []
    for driver, demo in episodes:
        for algorithm in algorithms:
            keys.append((demo.id, algorithm))
            body = _train_body(
                driver.id, [demo.id], algorithm, seed, populations, train_fraction=SPLIT
            )
            jobs.append(client.create_job(body))
    trained = _wait_all(client, jobs, timeout, report)
    return {key: job["result"]["controller_id"] for key, job in zip(keys, trained, strict=True)}


def _score_all(
    client: Any,
    episodes: list[tuple[Any, Any]],
    algorithms: tuple[str, ...],
    controller_of: dict[tuple[str, str], str],
    closed_loop: str,
    timeout: float,
    report: BenchProgress | None,
) -> list[dict[str, Any]]:
    """One evaluate job per episode, all its controllers on the last 30 %; a row each."""
    jobs = [
        client.create_job(
            {
                "kind": "evaluate",
                "demonstration_ids": [demo.id],
                "split": SPLIT,
                "closed_loop": closed_loop,
                "plots": False,
                "controller_ids": [controller_of[(demo.id, a)] for a in algorithms],
            }
        )
        for _, demo in episodes
    ]
    scored = _wait_all(client, jobs, timeout, report)
    per = []
    for (driver, demo), job in zip(episodes, scored, strict=True):
        row: dict[str, Any] = {"episode": demo.name, "driver": driver.name}
        pairs = {p["controller_id"]: p for p in job["result"]["pairs"]}
        for algorithm in algorithms:
            pair = pairs[controller_of[(demo.id, algorithm)]]
            row[REPORT_NAME.get(algorithm, algorithm)] = {k: pair[k] for k in PAIR_KEYS}
        per.append(row)
    return per


def run(
    data: str,
    *,
    limit: int | None = None,
    seed: int = 0,
    algorithms: tuple[str, ...] = DEFAULT_ALGORITHMS,
    executor: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
    cross_episode: bool = False,
    closed_loop: str = "sumo",
    timeout: float = 7200.0,
    progress: bool = False,
) -> dict[str, Any]:
    """The protocol through a loopback service; with ``progress``, each finished job and the
    time left on stderr."""
    env = _service_env(executor, workers, ray_address, timeout)
    started = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp, LocalService(Path(tmp), env) as service:
        client = service.client()
        imported = client.import_demonstrations(data)
        episodes = select(
            [(item.driver, demo) for item in imported.drivers for demo in item.demonstrations],
            limit,
            seed,
        )
        names = [REPORT_NAME.get(a, a) for a in algorithms]
        total = len(episodes) * (len(algorithms) + 1)
        report = BenchProgress("job", total) if progress else None
        populations: dict[str, str] = {}
        described = None
        if "gbirl" in algorithms:
            drivers = [item.driver for item in imported.drivers]
            populations, described = _fold_populations(client, drivers, seed, timeout)
        with report or contextlib.nullcontext():
            controller_of = _train_all(
                client, episodes, algorithms, seed, timeout, report, populations
            )
            per = _score_all(
                client, episodes, algorithms, controller_of, closed_loop, timeout, report
            )
        result: dict[str, Any] = {
            "data": Path(data).name,
            "episodes": len(per),
            "closed_loop": closed_loop,
            "via": f"service jobs ({executor} executor)",
            "protocol": "train on first 70 % (train_fraction), evaluate in closed loop on the "
            "last 30 % from the observed state",
            "seed": seed,
            "algorithms": _summary(per, names),
            "per_episode": per,
        }
        if "idm" in algorithms:
            add_paired(result, per, names)
        if described is not None:
            result["population"] = described
        if "idm" in algorithms:
            add_reference(result, select(load_episodes(data), limit, seed))
        if cross_episode:
            result["cross_episode"] = _cross_episode(
                client,
                imported,
                algorithms,
                names,
                seed,
                closed_loop,
                timeout,
                progress,
                populations,
            )
    result["wall_seconds"] = round(time.monotonic() - started, 1)
    return result


def _cross_episode(
    client: Any,
    imported: Any,
    algorithms: tuple[str, ...],
    names: list[str],
    seed: int,
    closed_loop: str,
    timeout: float,
    progress: bool = False,
    populations: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Fit on a driver's other runs, score on a held-out run (whole episodes); GBIRL's
    population model is the driver's fold's, as in the 70/30 protocol."""
    folds = []
    for item in imported.drivers:
        runs: dict[str, list[Any]] = defaultdict(list)
        for demo in item.demonstrations:
            runs[_run_of(demo.name)].append(demo)
        if len(runs) < 2:
            continue
        for held_out, test_demos in runs.items():
            train_ids = [d.id for r, ds in runs.items() if r != held_out for d in ds]
            jobs = [
                client.create_job(
                    _train_body(item.driver.id, train_ids, a, seed, populations or {})
                )
                for a in algorithms
            ]
            folds.append((item.driver.name, held_out, test_demos, jobs))
    per = []
    report = BenchProgress("cross-episode fold", len(folds)) if progress else None
    for driver, held_out, test_demos, jobs in folds:
        trained = _wait_all(client, jobs, timeout)
        ids = [j["result"]["controller_id"] for j in trained]
        job = client.wait_job(
            client.create_job(
                {
                    "kind": "evaluate",
                    "controller_ids": ids,
                    "split": None,
                    "plots": False,
                    "demonstration_ids": [d.id for d in test_demos],
                    "closed_loop": closed_loop,
                }
            )["id"],
            timeout=timeout,
        )
        if job["status"] != "succeeded":
            raise RuntimeError(f"cross-episode evaluation failed: {job.get('error')}")
        episode_of = {d.id: d.name for d in test_demos}
        for pair in job["result"]["pairs"]:
            name = names[ids.index(pair["controller_id"])]
            per.append(
                {
                    "driver": driver,
                    "held_out_run": held_out,
                    "episode": episode_of[pair["demonstration_id"]],
                    "algorithm": name,
                    **{k: pair[k] for k in ("spacing_rmspe", "speed_rmse", "collision")},
                }
            )
        if report is not None:
            report.step(f"{driver}, held-out run {held_out}")
    summary = {}
    for name in names:
        rows = [p for p in per if p["algorithm"] == name]
        if rows:
            summary[name] = {
                "median_spacing_rmspe": float(np.median([p["spacing_rmspe"] for p in rows])),
                "median_speed_rmse": float(np.median([p["speed_rmse"] for p in rows])),
                "episodes": len(rows),
            }
    by_episode: dict[tuple[str, str], dict[str, Any]] = defaultdict(dict)
    for p in per:
        by_episode[(p["driver"], p["episode"])][p["algorithm"]] = p
    return {
        "folds": len(folds),
        "algorithms": summary,
        PAIRED: paired_with_reference(list(by_episode.values()), names),
        "per_episode": per,
    }
