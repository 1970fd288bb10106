"""``map_tasks``: fan many calls out over the Ray cluster, results in order."""

from __future__ import annotations

import os

import pytest

pytestmark = [pytest.mark.ray, pytest.mark.timeout(300)]


def square_with_pid(x: int) -> tuple[int, int]:
    return x * x, os.getpid()


def test_map_tasks_runs_on_workers_in_order(ray_address: str) -> None:
    import ray

    from service.jobs.ray_executor import map_tasks

    try:
        results = map_tasks(square_with_pid, range(12), address=ray_address, max_in_flight=4)
        assert [r for r, _ in results] == [x * x for x in range(12)]
        assert os.getpid() not in {pid for _, pid in results}  # ran in Ray workers
    finally:
        ray.shutdown()
