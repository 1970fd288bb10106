"""``persona bench``: benchmarks that print JSON."""

from __future__ import annotations

import json
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Annotated, Any

import typer

from service.cli._common import (
    JsonOpt,
    bench_app,
    err,
)

# Benchmarks ------------------------------------------------------------------------------------


def _exit_on_sigterm(signum: int, _frame: FrameType | None) -> None:
    raise SystemExit(128 + signum)


@bench_app.callback()
def _bench_signals() -> None:
    # Several benchmarks run a loopback service (and its workers) in a child process, stopped
    # when their ``with`` block ends. Python's default SIGTERM ends the process without
    # unwinding, which left that service running; as SystemExit the blocks unwind and stop it.
    signal.signal(signal.SIGTERM, _exit_on_sigterm)


def _bench_output(result: dict[str, Any], as_json: bool, out: Path | None) -> None:
    text = json.dumps(result, indent=2, default=float)
    if out:
        out.write_text(text + "\n")
    if as_json or not out:
        sys.stdout.write(text + "\n")


@bench_app.command("vdp")
def bench_vdp(
    as_json: JsonOpt = False,
    plots: Annotated[Path | None, typer.Option(help="Directory for PNG figures.")] = None,
    out: Annotated[Path | None, typer.Option(help="Also write the JSON here.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the pattern draws.")] = 0,
) -> None:
    """The thesis's Van der Pol reproduction (Table 4)."""
    from service.bench import vdp

    _bench_output(
        vdp.run(plots=str(plots) if plots else None, seed=seed, progress=True), as_json, out
    )


@bench_app.command("realdata")
def bench_realdata(
    data: Annotated[Path, typer.Option(help="Multi-driver car-following CSV.")],
    limit: int | None = None,
    seed: int = 0,
    via_service: Annotated[
        bool, typer.Option("--via-service", help="Through jobs and SUMO's closed loop.")
    ] = False,
    executor: Annotated[str, typer.Option(help="With --via-service: local | ray")] = "local",
    workers: Annotated[int | None, typer.Option(help="With --via-service: job slots.")] = None,
    ray_address: Annotated[str | None, typer.Option(envvar="PERSONA_RAY_ADDRESS")] = None,
    cross_episode: Annotated[
        bool, typer.Option("--cross-episode", help="Also fit on other runs, score on one.")
    ] = False,
    as_json: JsonOpt = False,
    out: Annotated[Path | None, typer.Option(help="Also write the JSON here.")] = None,
    algorithms: Annotated[
        str | None, typer.Option(help="Comma-separated algorithms to compare.")
    ] = None,
) -> None:
    """Fit on 70 %, score closed-loop on 30 % of every episode: GBIRL vs baselines."""
    from service.bench import realdata

    chosen = _algorithms(algorithms, realdata.DEFAULT_ALGORITHMS)
    if via_service:
        from service.bench import realdata_service

        result = realdata_service.run(
            str(data),
            limit=limit,
            seed=seed,
            algorithms=chosen,
            executor=executor,
            workers=workers,
            ray_address=ray_address,
            cross_episode=cross_episode,
            progress=True,
        )
    else:
        result = realdata.run(
            data=str(data), limit=limit, seed=seed, algorithms=chosen, progress=True
        )
    _bench_output(result, as_json, out)


def _algorithms(given: str | None, known: tuple[str, ...]) -> tuple[str, ...]:
    """``--algorithms``, checked before any episode is read or any service starts."""
    if not given:
        return known
    chosen = tuple(given.split(","))
    problem = None
    if "" in chosen:
        problem = "empty algorithm name"
    elif len(set(chosen)) < len(chosen):
        problem = "an algorithm is listed twice"
    elif unknown := sorted(set(chosen) - set(known)):
        # a few names are enough to see the typo; a pasted list of thousands is not echoed
        named = ", ".join(unknown[:5]) + (
            f" and {len(unknown) - 5} more" if len(unknown) > 5 else ""
        )
        problem = f"unknown {named}; choose from {', '.join(known)}"
    if problem:
        raise typer.BadParameter(problem, param_hint="--algorithms")
    return chosen


@bench_app.command("population")
def bench_population(
    data: Annotated[list[Path], typer.Option(help="Multi-driver car-following CSV (repeat).")],
    seed: int = 0,
    workers: Annotated[int, typer.Option(min=1, max=8, help="Processes: one file each.")] = 1,
    ridges: Annotated[str, typer.Option(help="Ridge penalties tried, comma-separated.")] = (
        "1,10,100"
    ),
    strengths: Annotated[
        str, typer.Option(help="Prior strengths tried, comma-separated (0: the baseline).")
    ] = "0,0.003,0.01,0.03,0.1,0.3",
    widths: Annotated[
        str, typer.Option(help="Prior widths tried: global, length (comma-separated).")
    ] = "global,length",
    centres: Annotated[
        str, typer.Option(help="Prior centres tried: textbook, pooled (comma-separated).")
    ] = "textbook,pooled",
    as_json: JsonOpt = False,
    out: Annotated[Path | None, typer.Option(help="Also write the JSON here.")] = None,
    model_out: Annotated[
        Path | None,
        typer.Option(help="Instead: fit one model on every episode (the default's recipe)."),
    ] = None,
    time_drivers: Annotated[
        int | None,
        typer.Option(
            min=3,
            max=500,
            help="Instead: time training on this many one-minute drivers cut from the files.",
        ),
    ] = None,
) -> None:
    """Choose the population model's ridge and strength by grouped cross-validation inside
    the calibration parts of every file (the benchmark's test parts are never read)."""
    from service.bench import population
    from service.bench.realdata import load_episodes

    try:  # checked before the files are read and minutes are spent
        ridge_grid = population.parse_numbers(ridges, hi=1e6)
        strength_grid = population.parse_numbers(strengths, hi=100.0)
        width_grid = population.parse_choices(widths, population.WIDTHS)
        centre_grid = population.parse_choices(centres, population.CENTRES)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from e
    files = {p.name: load_episodes(str(p)) for p in data}
    if time_drivers:
        _bench_output(population.training_time(files, time_drivers), as_json, out)
        return
    if model_out:
        model = population.build(files, progress=True)
        model_out.write_text(json.dumps(model.to_dict(), indent=1) + "\n")
        return
    result = population.choose(
        files,
        ridges=ridge_grid,
        strengths=strength_grid,
        widths=width_grid,
        centres=centre_grid,
        seed=seed,
        workers=workers,
        progress=True,
    )
    _bench_output(result, as_json, out)


@bench_app.command("coldstart")
def bench_coldstart(
    data: Annotated[Path, typer.Option(help="Multi-driver car-following CSV.")],
    seconds: Annotated[str, typer.Option(help="Lengths fitted on: seconds or 'all'.")] = (
        "10,30,60,all"
    ),
    limit: int | None = None,
    seed: int = 0,
    as_json: JsonOpt = False,
    out: Annotated[Path | None, typer.Option(help="Also write the JSON here.")] = None,
    plot: Annotated[Path | None, typer.Option(help="Also draw the curve as a PNG here.")] = None,
) -> None:
    """Fit on the first seconds of every episode's 70 %, score on its last 30 %."""
    from service.bench import coldstart

    try:
        lengths = coldstart.parse_seconds(seconds)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--seconds") from e
    result = coldstart.run(str(data), seconds=lengths, limit=limit, seed=seed, progress=True)
    if plot:
        from service import plots

        medians = {k: v["median_spacing_rmspe"] for k, v in result["algorithms"].items()}
        plot.write_bytes(plots.coldstart_curve(lengths, medians, title=result["data"]))
    _bench_output(result, as_json, out)


@bench_app.command("personas")
def bench_personas(
    recorder: Annotated[str, typer.Option(help="sumo (leader_replay) | numpy")] = "sumo",
    as_json: JsonOpt = False,
    out: Annotated[Path | None, typer.Option(help="Also write the JSON here.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the leaders and the fits.")] = 0,
    algorithms: Annotated[
        str | None, typer.Option(help="Comma-separated algorithms to compare.")
    ] = None,
    models: Annotated[
        str, typer.Option(help="Comma-separated car-following models: IDM,Krauss,EIDM,ACC,W99.")
    ] = "IDM",
    duration_s: Annotated[
        float,
        typer.Option(help="Seconds of each recording (fitted and held out).", min=10.0, max=1800.0),
    ] = 300.0,
) -> None:
    """Synthetic personas (IDM, or SUMO's other car-following models): accuracy and
    personalisation."""
    from service.bench import personas

    if recorder not in personas.RECORDERS:
        choices = " | ".join(personas.RECORDERS)
        raise typer.BadParameter(f"{recorder!r}: use {choices}", param_hint="--recorder")
    try:
        chosen_models = personas.parse_models(models)
    except ValueError as e:
        raise typer.BadParameter(str(e), param_hint="--models") from e
    if recorder == "numpy" and chosen_models != ("IDM",):
        raise typer.BadParameter(
            "the numpy recorder drives IDM only; use --recorder sumo for other models",
            param_hint="--recorder",
        )
    chosen = tuple(algorithms.split(",")) if algorithms else personas.DEFAULT_ALGORITHMS
    result = personas.run(
        seed=seed,
        duration_s=duration_s,
        algorithms=chosen,
        record_fn=personas.RECORDERS[recorder],
        progress=True,
        models=chosen_models,
    )
    _bench_output(result, as_json, out)


@bench_app.command("sim")
def bench_sim(
    steps: int = 2000,
    scenario: str = "highway_straight",
    as_json: JsonOpt = False,
    out: Annotated[Path | None, typer.Option(help="Also write the JSON here.")] = None,
) -> None:
    """Steps per second: bare libsumo, session, WebSocket, REST, TraCI."""
    from service.bench import service_sim

    _bench_output(service_sim.run(scenario=scenario, steps=steps, progress=True), as_json, out)


@bench_app.command("jobs")
def bench_jobs(
    n: Annotated[int, typer.Option("-n", help="Jobs per configuration.")] = 16,
    executor: Annotated[str, typer.Option(help="local | ray")] = "local",
    ray_address: Annotated[str | None, typer.Option(envvar="PERSONA_RAY_ADDRESS")] = None,
    as_json: JsonOpt = False,
    out: Annotated[Path | None, typer.Option(help="Also write the JSON here.")] = None,
    kind: Annotated[
        str | None, typer.Option(help="train | record (default: what the executor can run).")
    ] = None,
    rounds: Annotated[
        int,
        typer.Option(
            min=1, max=20, help="Measure 1 vs 2 workers this many times; report the median."
        ),
    ] = 1,
) -> None:
    """Throughput of N identical short jobs on 1 vs 2 workers."""
    from service.bench import jobs

    report = jobs.run(n, executor, kind=kind, ray_address=ray_address, rounds=rounds, progress=True)
    _bench_output(report, as_json, out)


@bench_app.command("api")
def bench_api(
    concurrency: int = 16,
    seconds: float = 8.0,
    as_json: JsonOpt = False,
    out: Annotated[Path | None, typer.Option(help="Also write the JSON here.")] = None,
) -> None:
    """Request rate and latency under concurrent clients (loopback, bounded)."""
    from service.bench import api_load

    _bench_output(api_load.run(concurrency, seconds), as_json, out)


@bench_app.command("fuzz")
def bench_fuzz(
    max_examples: Annotated[int, typer.Option(help="Cases per operation, mode and key.")] = 100,
    seconds: Annotated[float, typer.Option(help="Time budget; stops after it.")] = 1800.0,
    as_json: JsonOpt = False,
    out: Annotated[Path | None, typer.Option(help="Also write the JSON here.")] = None,
) -> None:
    """Schemathesis on every operation (valid and invalid data, two accounts): 5xx, mismatches."""
    from service.bench import fuzz

    _bench_output(fuzz.run(max_examples, seconds), as_json, out)


@bench_app.command("health")
def bench_health(
    seconds: Annotated[float, typer.Option(min=1, max=120, help="Length of each phase.")] = 10.0,
    as_json: JsonOpt = False,
    out: Annotated[Path | None, typer.Option(help="Also write the JSON here.")] = None,
) -> None:
    """Health and /v1/me latency while one client works a session flat out (loopback)."""
    from service.bench import health_load

    _bench_output(health_load.run(seconds), as_json, out)


@bench_app.command("all")
def bench_all(
    real_data: Annotated[
        list[Path] | None, typer.Option("--real-data", help="Multi-driver CSV (repeat).")
    ] = None,
    out_dir: Annotated[Path, typer.Option(help="Where each benchmark's JSON goes.")] = Path(
        "bench/out"
    ),
    markdown: Annotated[Path | None, typer.Option(help="Regenerate this Markdown record.")] = None,
    ray_address: Annotated[str | None, typer.Option(envvar="PERSONA_RAY_ADDRESS")] = None,
    from_json: Annotated[
        Path | None, typer.Option(help="Re-render a saved `bench all --json` result.")
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Every benchmark, each in its own process; optionally rewrite docs/benchmarks.md."""
    from service.bench import record

    if from_json:
        results = json.loads(from_json.read_text())
    else:
        results = record.run_all(
            out_dir, real_data=[str(p) for p in real_data or []], ray_address=ray_address
        )
    if markdown:
        markdown.write_text(record.markdown(results))
        err.print(f"wrote {markdown}")
    _bench_output(results, as_json, None)
