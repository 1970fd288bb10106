"""Job throughput: N identical short jobs on 1 worker vs 2 workers.

    persona bench jobs --json                              # embedded executor
    persona bench jobs --executor ray --ray-address 127.0.0.1:6379 --json

Each configuration gets a fresh data directory (SQLite), one account, one driver and one
synthetic demonstration; the executor starts, and the clock runs from the first of the N
submissions until the last job has finished. Before the clock starts,
one untimed job per worker runs on the same executor, so the page cache and any worker
processes the executor keeps (Ray's) are warm: the figure is steady-state throughput.
The job is a real one: ``train`` with the ``idm`` baseline when the IRL library is
installed, else ``record`` (a short SUMO persona recording).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

from service.bench.progress import BenchProgress
from service.bench.synthetic import demo_csv


def _spin(_: int) -> float:
    started = time.perf_counter()
    x = 0
    for i in range(8_000_000):
        x += i
    return time.perf_counter() - started


def machine_parallel_ratio() -> float:
    """What 2 processes get over 1 on this machine right now (pure CPU work): the ceiling
    for the jobs ratio. A busy shared machine shows well under 2."""
    import multiprocessing

    context = multiprocessing.get_context("spawn")
    with context.Pool(2) as pool:
        pool.map(_spin, [0, 0])  # start both workers before timing
        started = time.perf_counter()
        pool.map(_spin, [0])
        one = time.perf_counter() - started
        started = time.perf_counter()
        pool.map(_spin, [0, 1], chunksize=1)
        two = time.perf_counter() - started
    return round(2 * one / two, 3)


def _default_kind() -> str:
    try:
        from service.irl import ALGORITHMS

        return "train" if "idm" in ALGORITHMS else "record"
    except ImportError:
        return "record"


def _one(
    n: int, workers: int, executor: str, kind: str, ray_address: str | None, warmup: bool
) -> dict[str, Any]:
    from sqlalchemy import select

    from service.config import Settings
    from service.domain import accounts, demonstrations, drivers
    from service.domain import jobs as jobs_domain
    from service.jobs.executors import start_executor
    from service.jobs.queue import TERMINAL
    from service.state import Services
    from service.storage.models import Job

    with tempfile.TemporaryDirectory(prefix="persona-bench-") as tmp:
        settings = Settings.model_validate(
            {
                "data_dir": Path(tmp),
                "executor": executor,
                "workers": workers,
                "ray_address": ray_address,
                "admin_key": "bench-admin-key",
                "max_queued_jobs_per_account": 10_000,
                "max_running_jobs_per_account": 64,
                "max_active_jobs_per_account": 10_000,
            }
        )
        services = Services.create(settings)
        canonical = demonstrations.prepare_upload(demo_csv(), fmt="csv", max_rows=10**6)
        with services.tx() as db:
            account, _ = accounts.create_account(db, "bench")
            driver = drivers.create(db, account, "bench driver")
            demo = demonstrations.store(
                db, services.blobs, account, driver.id, canonical, source="upload"
            )
        if kind == "train":
            body: dict[str, Any] = {
                "kind": "train",
                "driver_id": driver.id,
                "demonstration_ids": [demo.id],
                "algorithm": "idm",
                "config": {},
            }
        else:
            body = {"kind": "record", "driver_id": driver.id, "duration_s": 60.0}

        def wait(ids: list[str], timeout: float = 1800) -> list[str]:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                # read-only: a poller must not take SQLite's write lock from the workers; one
                # query for all jobs, so the poller's own CPU stays small beside two workers
                with services.read() as db:
                    statuses = list(db.scalars(select(Job.status).where(Job.id.in_(ids))))
                if len(statuses) == len(ids) and all(s in TERMINAL for s in statuses):
                    return statuses
                time.sleep(0.05)
            raise TimeoutError("bench jobs did not finish")

        executor_obj = None
        try:
            executor_obj = start_executor(services)
            services.executor = executor_obj
            if warmup:
                # One job per worker, at once, on the executor that is then timed: the page
                # cache is warm and so is every worker process the executor keeps (Ray reuses
                # its workers; a cold one pays its imports once, which is not throughput).
                warm = [jobs_domain.submit(services, account, body)[0].id for _ in range(workers)]
                wait(warm)
            started = time.monotonic()
            ids = [jobs_domain.submit(services, account, body)[0].id for _ in range(n)]
            statuses = wait(ids)
            elapsed = time.monotonic() - started
        finally:
            if executor_obj is not None:
                executor_obj.stop()
            services.engine.dispose()
    failed = [s for s in statuses if s != "succeeded"]
    if failed:
        raise RuntimeError(f"{len(failed)} of {n} bench jobs did not succeed: {failed}")
    return {"workers": workers, "seconds": round(elapsed, 3), "jobs_per_s": round(n / elapsed, 3)}


def run(
    n: int = 16,
    executor: str = "local",
    *,
    kind: str | None = None,
    ray_address: str | None = None,
    rounds: int = 1,
    progress: bool = False,
) -> dict[str, Any]:
    """Throughput of ``n`` identical jobs on 1 and on 2 workers; ``ratio`` = 2-worker / 1
    (with ``progress``, each stage on stderr).

    With ``rounds`` > 1 the pair is measured that many times one after the other, each with
    its own machine ratio, and the figures are the medians over rounds: on a shared machine
    what two processes get swings between minutes, and a ratio is only meaningful against
    what the machine allowed in the same round."""
    kind = kind or _default_kind()
    if executor == "ray":
        ray_address = ray_address or os.environ.get("PERSONA_RAY_ADDRESS")
        if not ray_address:
            raise ValueError("the Ray bench needs --ray-address or PERSONA_RAY_ADDRESS")
    if not 1 <= rounds <= 20:
        raise ValueError("rounds must be between 1 and 20")
    report = BenchProgress("stage", 3 * rounds) if progress else None
    measured = []
    for _ in range(rounds):
        machine = machine_parallel_ratio()
        if report is not None:
            report.step(f"the machine runs 2 processes {machine:.2f}x as fast as 1")
        one = _one(n, 1, executor, kind, ray_address, warmup=True)
        if report is not None:
            report.step(f"1 worker: {one['jobs_per_s']:.2f} jobs/s")
        two = _one(n, 2, executor, kind, ray_address, warmup=True)
        if report is not None:
            report.step(f"2 workers: {two['jobs_per_s']:.2f} jobs/s")
        measured.append(
            {
                "machine_parallel_ratio": machine,
                "one_worker": one,
                "two_workers": two,
                "ratio": round(two["jobs_per_s"] / one["jobs_per_s"], 3),
            }
        )
    # the round whose ratio is the median stands for the run (the lower middle one when even)
    middle = sorted(measured, key=lambda r: r["ratio"])[(rounds - 1) // 2]
    result: dict[str, Any] = {
        "machine_parallel_ratio": middle["machine_parallel_ratio"],
        "loadavg_1m": round(os.getloadavg()[0], 2),
        "bench": "jobs",
        "executor": executor,
        "kind": kind,
        "n": n,
        "cpus": os.cpu_count(),
        "one_worker": middle["one_worker"],
        "two_workers": middle["two_workers"],
        "jobs_per_s_1": middle["one_worker"]["jobs_per_s"],
        "jobs_per_s_2": middle["two_workers"]["jobs_per_s"],
        "ratio": middle["ratio"],
    }
    if rounds > 1:
        result["rounds"] = measured
    return result
