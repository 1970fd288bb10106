"""The jobs bench's rounds: each round is a 1-worker and a 2-worker measurement with its own
machine ratio, and the run reports the round whose ratio is the median."""

from __future__ import annotations

import itertools

import pytest

from service.bench import jobs


def test_rounds_report_the_median_round(monkeypatch: pytest.MonkeyPatch) -> None:
    # rounds with ratios 1.5, 2.0, 1.8 (1-worker throughput 1.0 each time)
    two_worker_rates = iter([1.5, 2.0, 1.8])
    machine = itertools.count(1)

    def fake_one(n, workers, executor, kind, ray_address, warmup):  # type: ignore[no-untyped-def]
        rate = 1.0 if workers == 1 else next(two_worker_rates)
        return {"workers": workers, "seconds": n / rate, "jobs_per_s": rate}

    monkeypatch.setattr(jobs, "_one", fake_one)
    monkeypatch.setattr(jobs, "machine_parallel_ratio", lambda: float(next(machine)))
    report = jobs.run(4, "local", kind="train", rounds=3)
    assert [r["ratio"] for r in report["rounds"]] == [1.5, 2.0, 1.8]
    assert report["ratio"] == 1.8
    assert report["jobs_per_s_2"] == 1.8 and report["jobs_per_s_1"] == 1.0
    assert report["machine_parallel_ratio"] == 3.0  # the third round's
    assert report["two_workers"]["jobs_per_s"] == 1.8


def test_one_round_keeps_the_report_as_it_was(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(
        jobs,
        "_one",
        lambda n, workers, *a, **k: {"workers": workers, "seconds": 1.0, "jobs_per_s": workers},
    )
    monkeypatch.setattr(jobs, "machine_parallel_ratio", lambda: 1.9)
    report = jobs.run(4, "local", kind="train")
    assert "rounds" not in report and report["ratio"] == 2.0


@pytest.mark.parametrize("rounds", [0, 21])
def test_rounds_are_bounded(rounds: int) -> None:
    with pytest.raises(ValueError, match="rounds"):
        jobs.run(4, "local", kind="train", rounds=rounds)
