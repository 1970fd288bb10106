"""Background work and what it leaves: train, jobs, controllers, evaluate, run, artifacts."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from service.cli._common import (
    PAGE,
    JsonOpt,
    app,
    artifacts_app,
    client,
    console,
    controllers_app,
    emit,
    err,
    fail,
    id_table,
    jobs_app,
    resolve_driver,
    resolve_id,
    resolve_ids,
    resolve_population,
    run_client,
)

# Jobs ------------------------------------------------------------------------------------------


def _job_table(jobs: list[dict[str, Any]]) -> Table:
    table = Table("id", "kind", "status", "progress", "phase", "loss", "attempts", "created")
    for j in jobs:
        loss = "" if j.get("loss") is None else f"{j['loss']:.4g}"
        table.add_row(
            j["id"],
            j["kind"],
            j["status"],
            f"{100 * j.get('progress', 0):.0f} %",
            j.get("phase", ""),
            loss,
            str(j.get("attempts", 0)),
            str(j["created_at"])[:19],
        )
    return table


def watch_job(c: Any, job_id: str, *, quiet: bool = False) -> dict[str, Any]:
    """Follow a job with a progress bar (phase and live loss) until it ends."""
    from rich.progress import (
        BarColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    if quiet:
        return dict(c.wait_job(job_id))
    job = c.get_job(job_id)  # a wrong id is a 404 before any progress bar is drawn
    columns = (
        TextColumn("[bold]{task.fields[phase]}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f} %"),
        TextColumn("loss {task.fields[loss]}"),
        TimeElapsedColumn(),
        TextColumn("left"),
        # estimated from the progress made so far, so it shows from the first stage on
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=err, transient=False) as progress:
        task = progress.add_task(job_id, total=1.0, phase="queued", loss="–")
        while True:
            loss = "–" if job.get("loss") is None else f"{job['loss']:.4g}"
            progress.update(
                task,
                completed=job.get("progress", 0),
                phase=job.get("phase") or job["status"],
                loss=loss,
            )
            if job["status"] in ("succeeded", "failed", "cancelled"):
                return dict(job)
            time.sleep(0.5)
            job = c.get_job(job_id)


def _figure(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, int | float) else str(value)


# The controller's own quality figures after training, in the order they are printed.
TRAINING_FIGURES = (
    ("calibration_spacing_rmspe", "calibration spacing RMSPE"),
    ("holdout_spacing_rmspe", "holdout spacing RMSPE"),
    ("unshrunk_calibration_spacing_rmspe", "calibration spacing RMSPE before shrinkage"),
)


def training_summary(result: dict[str, Any]) -> list[str]:
    """Lines that tell how well the trained controller fits: calibration and holdout."""
    metrics = result.get("metrics") or {}
    lines = [f"controller {result.get('controller_id')} ({result.get('algorithm', '')})"]
    for key, label in TRAINING_FIGURES:
        if metrics.get(key) is not None:
            lines.append(f"  {label}: {_figure(metrics[key])}")
    if not any(metrics.get(key) is not None for key, _ in TRAINING_FIGURES[:2]):
        lines.append("  (no calibration or holdout figure: see `persona controllers show`)")
    return lines


def _end_of_job(job: dict[str, Any]) -> None:
    if job["status"] != "succeeded":
        fail(f"job {job['id']} {job['status']}: {job.get('error') or ''}".rstrip(": "))


@app.command()
def train(
    driver: str,
    demo: Annotated[list[str], typer.Option("--demo", help="Demonstration id (repeat).")],
    algorithm: Annotated[str, typer.Option(help="gbirl | idm | idm_default | bc")] = "gbirl",
    config: Annotated[str | None, typer.Option(help="Algorithm config as JSON.")] = None,
    wait: Annotated[bool, typer.Option("--wait", help="Follow the job to its end.")] = False,
    idempotency_key: Annotated[str | None, typer.Option(help="Idempotency-Key header.")] = None,
    train_fraction: Annotated[
        float | None,
        typer.Option(help="Train on this first fraction of each demonstration only (0..1)."),
    ] = None,
    population: Annotated[
        str | None,
        typer.Option(help="A population model's id, or 'default': its prior on GBIRL's intent."),
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Train a personal controller for DRIVER from demonstrations (a background job)."""
    c = client()
    try:
        algorithm_config = json.loads(config) if config else {}
    except ValueError as exc:
        fail(f"--config is not JSON: {exc}")
    body: dict[str, Any] = {
        "kind": "train",
        "driver_id": resolve_driver(c, driver),
        "demonstration_ids": resolve_ids(c, "dem", demo),
        "algorithm": algorithm,
        "config": algorithm_config,
    }
    if train_fraction is not None:
        body["train_fraction"] = train_fraction
    if population is not None:
        body["population"] = resolve_population(c, population)
    job = run_client(lambda: c.create_job(body, idempotency_key))
    if not wait:
        emit(job, as_json, text=job["id"])
        return
    job = run_client(lambda: watch_job(c, job["id"], quiet=as_json))
    if as_json:
        emit(job, True)
    elif job["status"] == "succeeded":
        console.print("\n".join(training_summary(job["result"])), markup=False, highlight=False)
    if job["status"] != "succeeded":
        if as_json:
            raise typer.Exit(1)
        _end_of_job(job)


@jobs_app.command("list")
def jobs_list(
    status: str | None = None, kind: str | None = None, limit: int = 50, as_json: JsonOpt = False
) -> None:
    result = run_client(lambda: client().list_jobs(status=status, kind=kind, limit=limit))
    emit(result, as_json, _job_table(result["data"]))


@jobs_app.command("show")
def jobs_show(job_id: str, as_json: JsonOpt = False) -> None:
    c = client()
    emit(c.get_job(resolve_id(c, "job", job_id)), as_json)


@jobs_app.command("watch")
def jobs_watch(job_id: str, as_json: JsonOpt = False) -> None:
    """Follow a job until it ends; exit code 1 unless it succeeded."""
    c = client()
    job = run_client(lambda: watch_job(c, resolve_id(c, "job", job_id), quiet=as_json))
    emit(job, as_json, text=f"{job['id']} {job['status']} {job.get('error') or ''}")
    if job["status"] != "succeeded":
        raise typer.Exit(1)


@jobs_app.command("cancel")
def jobs_cancel(job_id: str, as_json: JsonOpt = False) -> None:
    c = client()
    job = c.cancel_job(resolve_id(c, "job", job_id))
    emit(job, as_json, text=f"{job['id']} {job['status']}")


# Controllers -----------------------------------------------------------------------------------


@controllers_app.command("list")
def controllers_list(
    driver: Annotated[str | None, typer.Option(help="A driver's name or id.")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Your controllers (newest last); * marks the one that drives for its driver."""
    c = client()
    driver_id = resolve_driver(c, driver) if driver else None
    result = c.controllers(driver_id, limit=PAGE)
    table = id_table("id", "driver", "algorithm", "current", "calibration", "holdout", "created")
    table.columns[1].no_wrap = True
    for row in result.data:
        metrics = row.metrics or {}
        table.add_row(
            row.id,
            row.driver_id,
            row.algorithm,
            "*" if row.current else "",
            _figure(metrics.get("calibration_spacing_rmspe", "")),
            _figure(metrics.get("holdout_spacing_rmspe", "")),
            str(row.created_at)[:19],
        )
    emit(result, as_json, table)


@controllers_app.command("show")
def controllers_show(controller: str, as_json: JsonOpt = False) -> None:
    """A controller: parameters, metrics and lineage (demonstrations, job, config)."""
    c = client()
    emit(c.controller(resolve_id(c, "ctl", controller)), as_json)


@controllers_app.command("download")
def controllers_download(
    controller: str,
    output: Annotated[
        Path | None, typer.Option("--output", "-o", help="File or directory (default: ID.npz).")
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """The controller's .npz (JSON header and arrays; numpy alone runs it)."""
    c = client()
    controller_id = resolve_id(c, "ctl", controller)
    data = c.download_controller(controller_id)
    path = output or Path(f"{controller_id}.npz")
    if path.is_dir():
        path = path / f"{controller_id}.npz"
    path.write_bytes(data)
    emit(
        {"controller_id": controller_id, "path": str(path), "bytes": len(data)},
        as_json,
        text=f"wrote {len(data)} bytes to {path}",
    )


@controllers_app.command("activate")
def controllers_activate(controller: str, as_json: JsonOpt = False) -> None:
    """Make it the controller that drives for its driver."""
    c = client()
    row = c.activate_controller(resolve_id(c, "ctl", controller))
    emit(row, as_json, text=f"{row.id} now drives for {row.driver_id}")


@controllers_app.command("delete")
def controllers_delete(controller: str, as_json: JsonOpt = False) -> None:
    c = client()
    controller_id = resolve_id(c, "ctl", controller)
    c.delete_controller(controller_id)
    emit({"deleted": controller_id}, as_json, text=f"deleted {controller_id}")


# Evaluations, runs, artifacts ------------------------------------------------------------------

OutDirOpt = Annotated[
    Path, typer.Option("--output-dir", "-o", help="Where plots and files are saved.")
]
WaitOpt = Annotated[bool, typer.Option("--wait", help="Follow the job and show its result.")]


def save_artifacts(c: Any, job_id: str, directory: Path, *, only: str = "") -> list[Path]:
    """Download a job's artifacts (those whose name ends with ``only``) into ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    saved = []
    for artifact in c.list_artifacts(job_id).data:
        if not artifact.name.endswith(only):
            continue
        # The service names artifacts itself, but a name is never trusted as a path.
        path = directory / Path(artifact.name).name
        path.write_bytes(c.download_artifact(artifact.id))
        saved.append(path)
    return saved


def _follow(c: Any, job: Any, as_json: bool) -> dict[str, Any]:
    state = watch_job(c, job.id, quiet=as_json)
    if state["status"] != "succeeded":
        if as_json:
            emit(state, True)
            raise typer.Exit(1)
        _end_of_job(state)
    return state


# The rows of the evaluation table: (summary key, label). One column per controller keeps the
# table readable at 80 columns (controllers are few, metrics many).
EVALUATION_ROWS = (
    ("scored_on", "scored on"),
    ("median_spacing_rmspe", "spacing RMSPE (median)"),
    ("median_speed_rmse", "speed RMSE [m/s] (median)"),
    ("median_accel_ks", "accel KS (median)"),
    ("median_jerk_ks", "jerk KS (median)"),
    ("min_ttc_s", "min TTC [s]"),
    ("collisions", "collisions"),
    ("on_training_data", "on its training data"),
)


def evaluation_table(result: dict[str, Any]) -> Table:
    from rich.markup import escape

    summary = result.get("summary") or {}
    table = Table("metric")
    for controller_id, row in summary.items():
        table.add_column(f"{row.get('label', '')}\n{controller_id}", no_wrap=True)
    for key, label in EVALUATION_ROWS:
        cells = []
        for row in summary.values():
            value = row.get(key, "")
            cells.append(("yes" if value else "no") if isinstance(value, bool) else _figure(value))
        table.add_row(escape(label), *cells)
    return table


@app.command()
def evaluate(
    controllers: Annotated[list[str], typer.Argument(help="Controller ids (or prefixes).")],
    demo: Annotated[list[str], typer.Option("--demo", help="Demonstration id (repeat).")],
    closed_loop: Annotated[str, typer.Option(help="sumo | numpy")] = "sumo",
    split: Annotated[
        float, typer.Option(help="Score the part after this fraction; 0 scores all of it.")
    ] = 0.7,
    wait: WaitOpt = False,
    output_dir: OutDirOpt = Path("."),
    idempotency_key: Annotated[str | None, typer.Option(help="Idempotency-Key header.")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Score controllers against demonstrations in closed loop (a background job).

    With --wait: the metrics table, and the plots saved into --output-dir."""
    if closed_loop not in ("sumo", "numpy"):
        fail(f"--closed-loop {closed_loop!r}: use sumo or numpy")
    c = client()
    job = c.create_evaluation(
        resolve_ids(c, "ctl", controllers),
        resolve_ids(c, "dem", demo),
        split=split or None,
        closed_loop=closed_loop,
        idempotency_key=idempotency_key,
    )
    if not wait:
        emit(job, as_json, text=job.id)
        return
    state = _follow(c, job, as_json)
    result = state.get("result") or {}
    plots = save_artifacts(c, job.id, output_dir, only=".png")
    warnings = list(result.get("warnings") or [])
    if as_json:
        emit({**state, "saved": [str(p) for p in plots]}, True)
        return
    console.print(evaluation_table(result))
    for warning in warnings:
        err.print(f"warning: {warning}", markup=False, highlight=False, soft_wrap=True)
    for path in plots:
        console.print(f"plot {path}", markup=False, highlight=False, soft_wrap=True)
    console.print(f"evaluation {job.id}", markup=False, highlight=False)


def _dig(data: dict[str, Any], path: str) -> Any:
    for key in path.split("."):
        if not isinstance(data, dict):
            return None
        data = data.get(key)  # type: ignore[assignment]
    return data


# The run table: (label, path for all vehicles, path for the controlled ones) in the run's
# metrics; metrics.json (saved with --wait) holds every figure and every vehicle.
RUN_ROWS = (
    ("vehicles", "vehicles_seen", "vehicles_controlled"),
    ("mean speed [m/s]", "mean_speed.all", "mean_speed.controlled"),
    ("time headway p50 [s]", "time_headway_s.all.p50", "time_headway_s.controlled.p50"),
    ("TTC p5 [s]", "ttc_s.all.p5", "ttc_s.controlled.p5"),
    ("share of TTC below 3 s", "ttc_s.all.share_below_3s", "ttc_s.controlled.share_below_3s"),
    ("collisions", "collisions.total", "collisions.involving_controlled"),
    ("interventions", "", "interventions.total"),
    ("throughput [veh/h]", "throughput.veh_per_h", ""),
)


def run_table(metrics: dict[str, Any]) -> Table:
    """The run's headline figures, all vehicles against the controlled ones."""
    from rich.markup import escape

    table = Table("metric", "all vehicles", "controlled")
    for label, everyone, controlled in RUN_ROWS:
        cells = [_dig(metrics, path) if path else None for path in (everyone, controlled)]
        table.add_row(escape(label), *("" if c is None else _figure(c) for c in cells))
    return table


@app.command("run")
def run_(
    scenario: Annotated[str, typer.Argument(help="A scenario (see `persona scenarios`).")],
    controller: Annotated[
        list[str], typer.Option("--controller", help="Controller id (repeat: round robin).")
    ],
    duration: Annotated[float, typer.Option(help="Measured seconds of simulation.")],
    vehicles: Annotated[
        int | None, typer.Option(help="Drive the first N vehicles that appear.")
    ] = None,
    share: Annotated[
        float | None, typer.Option(help="Drive each appearing vehicle with this probability.")
    ] = None,
    seed: int = 0,
    wait: WaitOpt = False,
    output_dir: OutDirOpt = Path("."),
    idempotency_key: Annotated[str | None, typer.Option(help="Idempotency-Key header.")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Controllers driving vehicles among SUMO traffic (a background job).

    With --wait: the metrics, and the FCD output and plots saved into --output-dir."""
    if (vehicles is None) == (share is None):
        fail("give exactly one of --vehicles N or --share F")
    c = client()
    job = c.create_run(
        scenario,
        resolve_ids(c, "ctl", controller),
        duration_s=duration,
        count=vehicles,
        share=share,
        seed=seed,
        idempotency_key=idempotency_key,
    )
    if not wait:
        emit(job, as_json, text=job.id)
        return
    state = _follow(c, job, as_json)
    saved = save_artifacts(c, job.id, output_dir)
    if as_json:
        emit({**state, "saved": [str(p) for p in saved]}, True)
        return
    console.print(run_table((state.get("result") or {}).get("metrics") or {}))
    for path in saved:
        what = "fcd" if path.name.endswith(".xml") else "plot" if path.suffix == ".png" else "file"
        console.print(f"{what} {path}", markup=False, highlight=False, soft_wrap=True)
    console.print(f"run {job.id}", markup=False, highlight=False)


@artifacts_app.command("list")
def artifacts_list(job: str, as_json: JsonOpt = False) -> None:
    """The files a job produced."""
    c = client()
    result = c.list_artifacts(resolve_id(c, "job", job))
    table = id_table("id", "name", "type", "bytes")
    for artifact in result.data:
        table.add_row(artifact.id, artifact.name, artifact.media_type, str(artifact.size))
    emit(result, as_json, table)


@artifacts_app.command("download")
def artifacts_download(
    artifact: Annotated[str, typer.Argument(help="An artifact id, or a job id for all of them.")],
    output_dir: OutDirOpt = Path("."),
    as_json: JsonOpt = False,
) -> None:
    """Download an artifact (or every artifact of a job) into a directory."""
    c = client()
    if artifact.startswith("art_"):
        # Artifacts are listed per job only: the file name comes with the download itself.
        name, data = c.download_artifact_file(artifact)
        output_dir.mkdir(parents=True, exist_ok=True)
        path = output_dir / name
        path.write_bytes(data)
        saved = [path]
    else:
        saved = save_artifacts(c, resolve_id(c, "job", artifact), output_dir)
    emit(
        {"saved": [str(p) for p in saved]},
        as_json,
        text="\n".join(f"wrote {p}" for p in saved) or "no artifacts",
    )
