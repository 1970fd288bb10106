"""``persona bench all``: every benchmark in its own process, and the Markdown record.

Each benchmark runs as ``python -m service.cli bench NAME --json`` so that SUMO (one
simulation per process) and the job executors start clean, and a crash in one leaves
the others' figures. ``markdown()`` turns the JSON into ``docs/benchmarks.md``.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


def _machine() -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError):
        memory = float("nan")
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory_gib": round(memory, 1),
        "python": platform.python_version(),
        "system": platform.platform(terse=True),
    }


def _bench(name: str, args: list[str], out_dir: Path) -> dict[str, Any]:
    command = [sys.executable, "-m", "service.cli", "bench", name, *args, "--json"]
    started = time.monotonic()
    done = subprocess.run(command, capture_output=True, text=True)
    seconds = round(time.monotonic() - started, 1)
    # Paths of this machine stay out of the record: a file by its name, a folder as DIR.
    public = [
        Path(a).name if a.endswith(".csv") else "DIR" if a.startswith("/") else a for a in args
    ]
    shown = " ".join(["persona", "bench", name, *public, "--json"])
    if done.returncode != 0:
        return {"command": shown, "error": done.stderr[-3000:], "seconds": seconds}
    result = json.loads(done.stdout[done.stdout.index("{") :])
    out_dir.mkdir(parents=True, exist_ok=True)
    suffix = {"realdata": "-" + Path(args[1]).stem, "jobs": "-" + args[1]}.get(name, "")
    (out_dir / f"{name}{suffix}.json").write_text(json.dumps(result, indent=2))
    return {"command": shown, "result": result, "seconds": seconds}


def run_all(out_dir: Path, *, real_data: list[str], ray_address: str | None) -> dict[str, Any]:
    results: dict[str, Any] = {
        "machine": _machine(),
        "date": time.strftime("%Y-%m-%d", time.gmtime()),
        "runs": {},
    }
    runs = results["runs"]
    runs["sim"] = _bench("sim", [], out_dir)
    runs["vdp"] = _bench("vdp", ["--plots", str(out_dir / "vdp")], out_dir)
    runs["personas"] = _bench("personas", [], out_dir)
    for path in real_data:
        # Through the service: train jobs fanned out over the workers, SUMO closed loop; the
        # cross-episode protocol runs where a driver has several runs (none on the ring).
        runs[f"realdata:{Path(path).name}"] = _bench(
            "realdata", ["--data", path, "--via-service", "--cross-episode"], out_dir
        )
    runs["api"] = _bench("api", [], out_dir)
    runs["health"] = _bench("health", [], out_dir)
    runs["fuzz"] = _bench("fuzz", [], out_dir)
    runs["jobs:local"] = _bench("jobs", ["--executor", "local"], out_dir)
    if ray_address:
        runs["jobs:ray"] = _bench(
            "jobs", ["--executor", "ray", "--ray-address", ray_address], out_dir
        )
    return results


# The figures of the data's README (tools/idm_reference.py, same protocol, numpy closed loop).
REFERENCE = {"ring_road_tucson.csv": (0.222, 0.280), "openacc_zalazone.csv": (0.199, 0.280)}


def _reference(data: str | None) -> str:
    if data not in REFERENCE:
        return ""
    calibrated, default = REFERENCE[data]
    return (
        f" Reference script on the same data: calibrated IDM {calibrated}, default IDM "
        f"{default} (median spacing RMSPE)."
    )


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "–" if value is None else str(value)


def _table(header: list[str], rows: list[list[Any]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_fmt(c) for c in row) + " |" for row in rows]
    return lines


def _algorithms(result: dict[str, Any], keys: list[str]) -> list[str]:
    rows = [
        [name, *[figures.get(k) for k in keys]]
        for name, figures in result.get("algorithms", {}).items()
    ]
    return _table(["algorithm", *keys], rows)


def _health(r: dict[str, Any]) -> list[str]:
    lines = [
        f"Scenario {r['scenario']}, {r['seconds_per_phase']} s a phase; the probe is another "
        "client's `GET /v1/health` (`GET /v1/me` of another account in rest_burst).",
        "",
    ]
    lines += _table(
        ["phase", "probes", "p50 ms", "p99 ms", "max ms", "load steps/s"],
        [
            [k, v["probes"], v["p50_ms"], v["p99_ms"], v["max_ms"], v["load_steps_per_s"]]
            for k, v in r["phases"].items()
        ],
    )
    target = r["targets"]["health_p99_ms_while_streaming"]
    worst = r["health_p99_ms_while_streaming"]
    met = "met" if r.get("target_met") else "not met"
    return [*lines, "", f"Health p99 while streaming: {_fmt(worst)} ms (target < {target}: {met})."]


def _fuzz(r: dict[str, Any]) -> list[str]:
    rows = [[k, _fmt(r.get(k))] for k in ("operations", "cases", "server_errors",
                                         "schema_mismatches", "seconds") if k in r]  # fmt: skip
    return _table(["figure", "value"], rows)


def markdown(results: dict[str, Any]) -> str:
    machine = results["machine"]
    lines = [
        "# Benchmark record",
        "",
        "Regenerated by one command (the real-data files are not part of the repository):",
        "",
        "```bash",
        "persona bench all --real-data ring_road_tucson.csv --real-data openacc_zalazone.csv \\",
        "    --markdown docs/benchmarks.md",
        "```",
        "",
        f"Machine: {machine['cpu']}, {machine['cores']} cores, {machine['memory_gib']} GiB, "
        f"Python {machine['python']}, {machine['system']}; run on {results['date']}. "
        "These machines are shared and noisy: compare the figures of one run with each other "
        "(ratios), not across runs.",
        "",
    ]
    for note in results.get("notes", []):
        lines += [note, ""]
    for name, run in results["runs"].items():
        took = f"{run['seconds']} s" if run.get("seconds") is not None else "wall time not recorded"
        lines += [f"## {name}", "", f"`{run['command']}` ({took})", ""]
        if "error" in run:
            lines += ["Failed:", "", "```", run["error"].strip()[-1500:], "```", ""]
            continue
        lines += _section(name, run["result"])
        lines.append("")
    return "\n".join(lines)


def _section(name: str, r: dict[str, Any]) -> list[str]:
    """The figures of one benchmark run, by the benchmark's name."""
    if name == "sim":
        return _sim(r)
    if name == "vdp":
        return _vdp(r)
    if name.startswith("personas"):
        return _personas(r)
    if name.startswith("realdata"):
        return _realdata(r)
    if name == "api":
        return _api(r)
    if name == "health":
        return _health(r)
    if name == "fuzz":
        return _fuzz(r)
    if name.startswith("jobs"):
        return _jobs(r)
    return []


def _sim(r: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    rates = r["steps_per_s"]
    lines += _table(["loop", "steps/s"], [[k, v] for k, v in rates.items()])
    lines += [""] + _table(
        ["ratio", "value", "target"],
        [[k, v, r.get("targets", {}).get(k)] for k, v in r["ratios"].items()],
    )
    return lines


def _vdp(r: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    rl, irl = r["rl"], r["irl"]
    lines += _table(
        ["figure", "value", "target"],
        [
            ["RL iterations to converge", rl["iterations"], None],
            ["final ‖x‖ from (1, 1) after 10 s", rl["final_state_norm"], "< 1e-2"],
            ["max \\|u\\|", rl["max_abs_u"], None],
            ["IRL state RMSE (worst case)", irl["state_rmse"], "< 1e-2"],
            ["IRL control RMSE (worst case)", irl["control_rmse"], "< 0.1"],
        ],
    )
    return lines


def _personas(r: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    lines += [f"Recorder: {r.get('recorder')}.", ""]
    lines += _algorithms(r, ["median_spacing_rmspe", "seconds_per_driver"])
    lines += [
        "",
        f"Personalisation win rate: {_fmt(r.get('personalisation_win_rate'))} "
        "(target ≥ 0.9); GBIRL target spacing RMSPE < 0.10.",
    ]
    return lines


def _realdata(r: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    lines += [
        f"{r.get('episodes')} episodes, closed loop: {r.get('closed_loop')}, via "
        f"{r.get('via', 'one process')}, wall time {r.get('wall_seconds')} s. GBIRL "
        f"beats calibrated IDM on {_fmt(r.get('gbirl_beats_idm_calibrated_fraction'))} "
        "of the episodes." + _reference(r.get("data")),
        "",
    ]
    lines += _algorithms(
        r, ["median_spacing_rmspe", "mean_spacing_rmspe", "median_speed_rmse", "collisions"]
    )
    lines += _paired(r)
    ref = r.get("reference_protocol")
    if ref:
        lines += [
            "",
            "The reference protocol computed in the same run on the same episodes "
            f"(its own search and loop, leader held over each step): calibrated IDM "
            f"{_fmt(ref['idm_calibrated_median_spacing_rmspe'])}, default IDM "
            f"{_fmt(ref['idm_default_median_spacing_rmspe'])}; Persona's calibrated IDM "
            "at least as good: "
            f"{'yes' if r.get('idm_calibrated_at_least_reference') else 'no'}.",
        ]
    cross = r.get("cross_episode")
    if cross and cross.get("folds"):
        lines += [
            "",
            f"Cross-episode protocol ({cross.get('folds')} folds: fit on a driver's other "
            "runs, score a whole run of the same driver):",
            "",
        ]
        keys = ["median_spacing_rmspe", "median_speed_rmse", "episodes"]
        lines += _algorithms(cross, keys)
        lines += _paired(cross)
    return lines


def _paired(result: dict[str, Any]) -> list[str]:
    """Each algorithm against calibrated IDM episode by episode, if the run has it."""
    paired = result.get("paired_with_idm_calibrated")  # realdata.PAIRED
    if not paired:
        return []
    keys = ["better", "worse", "ratio_of_medians", "median_log_ratio", "mean_log_ratio"]
    rows = [[name, *[figures.get(k) for k in keys]] for name, figures in paired.items()]
    return [
        "",
        "Against calibrated IDM, episode by episode:",
        "",
        *_table(["algorithm", *keys], rows),
    ]


def _api(r: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    lines += [f"{r['concurrency']} concurrent clients, {r['server']}.", ""]
    lines += _table(
        ["endpoint", "requests/s", "p50 ms", "p95 ms", "p99 ms", "errors"],
        [
            [
                k,
                v["requests_per_s"],
                v["latency_ms"]["p50"],
                v["latency_ms"]["p95"],
                v["latency_ms"]["p99"],
                v["errors"],
            ]
            for k, v in r["endpoints"].items()
        ],
    )
    return lines


def _jobs(r: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    lines += _table(["workers", "jobs/s"], [[1, r["jobs_per_s_1"]], [2, r["jobs_per_s_2"]]])
    lines += [
        "",
        f"Ratio 2/1: {_fmt(r['ratio'])} (target ≥ 1.8); what the machine "
        f"allowed two CPU-bound processes at that moment: "
        f"{_fmt(r.get('machine_parallel_ratio'))}; load {r.get('loadavg_1m')}.",
    ]
    if r.get("rounds"):
        each = ", ".join(
            f"{_fmt(x['ratio'])} (machine {_fmt(x['machine_parallel_ratio'])})" for x in r["rounds"]
        )
        lines += ["", f"The median of {len(r['rounds'])} rounds; each round's ratio: {each}."]
    return lines
