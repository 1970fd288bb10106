"""The ``persona`` command (typer + rich). ``--json`` prints machine-readable output."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(
    help="Persona: learn how one person drives, drive like them in SUMO.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
drivers_app = typer.Typer(help="Drivers of your account.", no_args_is_help=True)
demos_app = typer.Typer(
    help="Demonstrations: record, import, list, show, export.", no_args_is_help=True
)
sessions_app = typer.Typer(help="Live SUMO sessions.", no_args_is_help=True)
jobs_app = typer.Typer(help="Background jobs.", no_args_is_help=True)
accounts_app = typer.Typer(help="Accounts and keys (admin).", no_args_is_help=True)
keys_app = typer.Typer(
    help="API keys: list, create, revoke (rotate = create, switch, revoke the old one).",
    no_args_is_help=True,
)
bench_app = typer.Typer(help="Benchmarks that print JSON.", no_args_is_help=True)
app.add_typer(drivers_app, name="drivers")
app.add_typer(demos_app, name="demos")
app.add_typer(sessions_app, name="sessions")
app.add_typer(jobs_app, name="jobs")
app.add_typer(accounts_app, name="accounts")
app.add_typer(keys_app, name="keys")
app.add_typer(bench_app, name="bench")

console = Console()
err = Console(stderr=True)

JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON.")]


class Context:
    url: str = os.environ.get("PERSONA_URL", "http://127.0.0.1:8000")
    api_key: str | None = None
    data_dir: str | None = None


ctx = Context()


@app.callback()
def main_options(
    url: Annotated[str, typer.Option(envvar="PERSONA_URL", help="Service URL.")] = ctx.url,
    api_key: Annotated[str | None, typer.Option(envvar="PERSONA_API_KEY", help="API key.")] = None,
    data_dir: Annotated[
        str | None,
        typer.Option(envvar="PERSONA_DATA_DIR", help="Where a local service keeps its key."),
    ] = None,
) -> None:
    ctx.url, ctx.api_key, ctx.data_dir = url, api_key, data_dir


def client() -> Any:
    from persona_client import Client, default_api_key

    return Client(ctx.url, api_key=ctx.api_key or default_api_key(ctx.data_dir))


def emit(data: Any, as_json: bool, table: Table | None = None, text: str | None = None) -> None:
    if as_json:
        sys.stdout.write(json.dumps(_plain(data), indent=2, default=str) + "\n")
    elif table is not None:
        console.print(table)
    elif text is not None:
        console.print(text)
    else:
        console.print_json(json.dumps(_plain(data), default=str))


def _plain(data: Any) -> Any:
    if hasattr(data, "model_dump"):
        return data.model_dump(mode="json")
    if isinstance(data, list):
        return [_plain(d) for d in data]
    return data


def run_client(fn: Any) -> Any:
    from persona_client import PersonaError

    try:
        return fn()
    except PersonaError as exc:
        err.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(1) from exc


def resolve_driver(c: Any, driver: str) -> str:
    """A driver id, or the name of one of the account's drivers."""
    if driver.startswith("drv_"):
        return driver
    for d in c.list_drivers(limit=1000).data:
        if d.name == driver:
            return str(d.id)
    err.print(f"[red]error:[/red] no driver named {driver!r}")
    raise typer.Exit(1)


def parse_params(values: list[str]) -> dict[str, float]:
    params = {}
    for item in values:
        key, sep, value = item.partition("=")
        if not sep:
            raise typer.BadParameter(f"{item!r}: use NAME=VALUE")
        params[key] = float(value)
    return params


# Service ---------------------------------------------------------------------------------------


@app.command()
def serve(
    host: Annotated[str | None, typer.Option(help="Bind address.")] = None,
    port: Annotated[int | None, typer.Option(help="Port.")] = None,
    data_dir: Annotated[Path | None, typer.Option(help="Data directory.")] = None,
    workers: Annotated[int | None, typer.Option(help="Job worker processes.")] = None,
    executor: Annotated[str | None, typer.Option(help="local | ray | none")] = None,
) -> None:
    """Run the service (API, sessions, and the embedded job executor)."""
    import uvicorn

    for name, value in (
        ("HOST", host),
        ("PORT", port),
        ("DATA_DIR", data_dir),
        ("WORKERS", workers),
        ("EXECUTOR", executor),
    ):
        if value is not None:
            os.environ[f"PERSONA_{name}"] = str(value)
    from service.app import create_app
    from service.config import Settings

    settings = _settings_or_exit(Settings)
    err.print(
        f"persona: serving on http://{settings.host}:{settings.port} "
        f"(data in {settings.data_dir}, executor {settings.executor})"
    )
    uvicorn.run(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        log_level="info",
        ws_max_size=2**24,
    )


@app.command()
def worker(
    data_dir: Annotated[Path | None, typer.Option(help="Data directory (blobs).")] = None,
    workers: Annotated[int | None, typer.Option(help="Job slots.")] = None,
    executor: Annotated[str | None, typer.Option(help="local | ray")] = None,
) -> None:
    """Run the job executor without the API, against the same database (scale-out)."""
    import signal
    import threading

    for name, value in (("DATA_DIR", data_dir), ("WORKERS", workers), ("EXECUTOR", executor)):
        if value is not None:
            os.environ[f"PERSONA_{name}"] = str(value)
    from service.config import Settings
    from service.jobs.executors import start_executor
    from service.state import Services

    settings = _settings_or_exit(Settings)
    if settings.executor == "none":
        err.print("[red]error:[/red] PERSONA_EXECUTOR=none runs no jobs; use local or ray")
        raise typer.Exit(2)
    services = Services.create(settings)
    running = start_executor(services)
    err.print(
        f"persona: worker with {running.workers} slot(s), executor {settings.executor}, "
        f"database {settings.resolved_database_url.split('@')[-1]}"
    )
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    stop.wait()
    running.stop()
    services.engine.dispose()


def _settings_or_exit(factory: Any) -> Any:
    try:
        return factory()
    except Exception as exc:  # pydantic's ValidationError names the variable
        err.print(f"[red]configuration error:[/red] {exc}")
        raise typer.Exit(2) from exc


@app.command()
def health(as_json: JsonOpt = False) -> None:
    """Is the service up?"""
    emit(run_client(lambda: client().health()), as_json)


@app.command()
def scenarios(as_json: JsonOpt = False) -> None:
    """List the SUMO scenarios."""
    result = run_client(lambda: client().list_scenarios())
    table = Table("name", "description", "step [s]")
    for sc in result.data:
        table.add_row(sc["name"], sc.get("description", ""), str(sc.get("step_length", "")))
    emit(result, as_json, table)


# Accounts --------------------------------------------------------------------------------------


@accounts_app.command("create")
def accounts_create(name: str, as_json: JsonOpt = False) -> None:
    """Create an account and print its API key (admin key needed)."""
    result = run_client(lambda: client().create_account(name))
    emit(result, as_json, text=f"account {result.account.id}\napi key {result.api_key}")


# Keys ------------------------------------------------------------------------------------------

AccountOpt = Annotated[
    str | None, typer.Option("--account", help="Another account's keys (admin key needed).")
]


@keys_app.command("list")
def keys_list(account: AccountOpt = None, as_json: JsonOpt = False) -> None:
    """Your keys (or an account's), working and revoked; never the keys themselves."""
    result = run_client(lambda: client().list_keys(account))
    table = Table("id", "prefix", "created", "revoked")
    for k in result.data:
        revoked = str(k.revoked_at)[:19] if k.revoked_at else ("yes" if k.revoked else "")
        table.add_row(k.id, k.prefix + "…", str(k.created_at)[:19], revoked)
    emit(result, as_json, table)


@keys_app.command("create")
def keys_create(account: AccountOpt = None, as_json: JsonOpt = False) -> None:
    """Create a key and print it once (only its hash is stored)."""
    result = run_client(lambda: client().create_key(account))
    emit(result, as_json, text=f"key {result.id}\napi key {result.api_key}")


@keys_app.command("revoke")
def keys_revoke(key_id: str) -> None:
    """Revoke a key (yours; the admin: any): it answers 401 from its next request."""
    run_client(lambda: client().revoke_key(key_id))
    err.print(f"revoked {key_id}")


# Drivers ---------------------------------------------------------------------------------------


@drivers_app.command("list")
def drivers_list(as_json: JsonOpt = False) -> None:
    result = run_client(lambda: client().list_drivers(limit=1000))
    table = Table("id", "name", "current controller", "created")
    for d in result.data:
        table.add_row(d.id, d.name, d.current_controller_id or "", str(d.created_at)[:19])
    emit(result, as_json, table)


@drivers_app.command("create")
def drivers_create(name: str, description: str = "", as_json: JsonOpt = False) -> None:
    result = run_client(lambda: client().create_driver(name, description))
    emit(result, as_json, text=result.id)


@drivers_app.command("show")
def drivers_show(driver: str, as_json: JsonOpt = False) -> None:
    c = client()
    emit(run_client(lambda: c.get_driver(resolve_driver(c, driver))), as_json)


@drivers_app.command("delete")
def drivers_delete(driver: str) -> None:
    c = client()
    run_client(lambda: c.delete_driver(resolve_driver(c, driver)))


# Demonstrations --------------------------------------------------------------------------------


@demos_app.command("import")
def demos_import(file: Path, as_json: JsonOpt = False) -> None:
    """Import a multi-driver car-following file: one driver per driver_id."""
    result = run_client(lambda: client().import_demonstrations(file))
    table = Table("driver", "driver id", "demonstrations")
    for item in result.drivers:
        table.add_row(item.driver.name, item.driver.id, str(len(item.demonstrations)))
    emit(result, as_json, table)


@demos_app.command("upload")
def demos_upload(driver: str, file: Path, name: str = "", as_json: JsonOpt = False) -> None:
    """Upload one demonstration (CSV, Parquet or JSON) for a driver."""
    c = client()
    result = run_client(lambda: c.upload_demonstration(resolve_driver(c, driver), file, name=name))
    emit(result, as_json, text=result.id)


@demos_app.command("record")
def demos_record(
    driver: str,
    model: Annotated[str, typer.Option(help="IDM | Krauss | ACC | EIDM")] = "IDM",
    param: Annotated[list[str] | None, typer.Option(help="NAME=VALUE, e.g. tau=1.5")] = None,
    duration: Annotated[float, typer.Option(help="Seconds of simulation.")] = 120.0,
    scenario: str = "leader_replay",
    seed: int = 0,
    as_json: JsonOpt = False,
) -> None:
    """Record a synthetic persona: SUMO's car-following model drives the ego."""
    c = client()
    result = run_client(
        lambda: c.record_persona(
            resolve_driver(c, driver),
            model=model,
            params=parse_params(param or []),
            duration_s=duration,
            scenario=scenario,
            seed=seed,
        )
    )
    emit(result, as_json, text=result.id)


@demos_app.command("list")
def demos_list(
    driver: Annotated[str | None, typer.Option()] = None, as_json: JsonOpt = False
) -> None:
    c = client()
    result = run_client(
        lambda: c.list_demonstrations(resolve_driver(c, driver) if driver else None, limit=1000)
    )
    table = Table("id", "driver", "name", "source", "rows", "duration [s]")
    for d in result.data:
        table.add_row(d.id, d.driver_id, d.name, d.source, str(d.rows), f"{d.duration_s:.1f}")
    emit(result, as_json, table)


@demos_app.command("show")
def demos_show(demo_id: str, as_json: JsonOpt = False) -> None:
    emit(run_client(lambda: client().get_demonstration(demo_id)), as_json)


@demos_app.command("export")
def demos_export(
    demo_id: str,
    output: Annotated[Path, typer.Option("--output", "-o", help="File to write.")],
    format: Annotated[str, typer.Option(help="parquet | csv")] = "parquet",
) -> None:
    data = run_client(lambda: client().download_demonstration(demo_id, format))
    output.write_bytes(data)
    err.print(f"wrote {len(data)} bytes to {output}")


@demos_app.command("delete")
def demos_delete(demo_id: str) -> None:
    run_client(lambda: client().delete_demonstration(demo_id))


# Sessions --------------------------------------------------------------------------------------


@sessions_app.command("list")
def sessions_list(as_json: JsonOpt = False) -> None:
    result = run_client(lambda: client().list_sessions())
    table = Table("id", "scenario", "steps", "pid", "alive")
    for sn in result.data:
        table.add_row(sn.id, sn.scenario, str(sn.steps), str(sn.pid), str(sn.alive))
    emit(result, as_json, table)


@sessions_app.command("create")
def sessions_create(scenario: str, seed: int | None = None, as_json: JsonOpt = False) -> None:
    result = run_client(lambda: client().create_session(scenario, seed=seed))
    emit(result, as_json, text=result.id)


@sessions_app.command("step")
def sessions_step(
    session_id: str,
    acceleration: float | None = None,
    throttle: float | None = None,
    brake: float | None = None,
    lane_change: int | None = None,
    steps: int = 1,
    as_json: JsonOpt = False,
) -> None:
    command = {
        k: v
        for k, v in dict(
            acceleration=acceleration,
            throttle=throttle,
            brake=brake,
            lane_change=lane_change,
            steps=steps,
        ).items()
        if v is not None
    }
    emit(run_client(lambda: client().step(session_id, **command)), as_json)


@sessions_app.command("close")
def sessions_close(session_id: str) -> None:
    run_client(lambda: client().delete_session(session_id))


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
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    if quiet:
        return dict(c.wait_job(job_id))
    columns = (
        TextColumn("[bold]{task.fields[phase]}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f} %"),
        TextColumn("loss {task.fields[loss]}"),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=err, transient=False) as progress:
        task = progress.add_task(job_id, total=1.0, phase="queued", loss="–")
        while True:
            job = c.get_job(job_id)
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


@app.command()
def train(
    driver: str,
    demo: Annotated[list[str], typer.Option("--demo", help="Demonstration id (repeat).")],
    algorithm: Annotated[str, typer.Option(help="gbirl | idm | idm_default | bc")] = "gbirl",
    config: Annotated[str | None, typer.Option(help="Algorithm config as JSON.")] = None,
    wait: Annotated[bool, typer.Option("--wait", help="Follow the job to its end.")] = False,
    idempotency_key: Annotated[str | None, typer.Option(help="Idempotency-Key header.")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Train a personal controller for DRIVER from demonstrations (a background job)."""
    c = client()
    body = {
        "kind": "train",
        "driver_id": resolve_driver(c, driver),
        "demonstration_ids": demo,
        "algorithm": algorithm,
        "config": json.loads(config) if config else {},
    }
    job = run_client(lambda: c.create_job(body, idempotency_key))
    if not wait:
        emit(job, as_json, text=job["id"])
        return
    job = run_client(lambda: watch_job(c, job["id"], quiet=as_json))
    if as_json:
        emit(job, True)
    elif job["status"] == "succeeded":
        console.print(f"controller {job['result'].get('controller_id')}")
    else:
        err.print(f"[red]job {job['id']} {job['status']}:[/red] {job.get('error') or ''}")
    if job["status"] != "succeeded":
        raise typer.Exit(1)


@jobs_app.command("list")
def jobs_list(
    status: str | None = None, kind: str | None = None, limit: int = 50, as_json: JsonOpt = False
) -> None:
    result = run_client(lambda: client().list_jobs(status=status, kind=kind, limit=limit))
    emit(result, as_json, _job_table(result["data"]))


@jobs_app.command("show")
def jobs_show(job_id: str, as_json: JsonOpt = False) -> None:
    emit(run_client(lambda: client().get_job(job_id)), as_json)


@jobs_app.command("watch")
def jobs_watch(job_id: str, as_json: JsonOpt = False) -> None:
    """Follow a job until it ends; exit code 1 unless it succeeded."""
    c = client()
    job = run_client(lambda: watch_job(c, job_id, quiet=as_json))
    emit(job, as_json, text=f"{job['id']} {job['status']} {job.get('error') or ''}")
    if job["status"] != "succeeded":
        raise typer.Exit(1)


@jobs_app.command("cancel")
def jobs_cancel(job_id: str, as_json: JsonOpt = False) -> None:
    job = run_client(lambda: client().cancel_job(job_id))
    emit(job, as_json, text=f"{job['id']} {job['status']}")


# Benchmarks ------------------------------------------------------------------------------------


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

    _bench_output(vdp.run(plots=str(plots) if plots else None, seed=seed), as_json, out)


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
        str | None, typer.Option(help="In one process: comma-separated algorithms to compare.")
    ] = None,
) -> None:
    """Fit on 70 %, score closed-loop on 30 % of every episode: GBIRL vs baselines."""
    if via_service:
        from service.bench import realdata_service

        result = realdata_service.run(
            str(data),
            limit=limit,
            seed=seed,
            executor=executor,
            workers=workers,
            ray_address=ray_address,
            cross_episode=cross_episode,
        )
    else:
        from service.bench import realdata

        chosen = tuple(algorithms.split(",")) if algorithms else realdata.DEFAULT_ALGORITHMS
        result = realdata.run(data=str(data), limit=limit, seed=seed, algorithms=chosen)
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
) -> None:
    """Three synthetic IDM personas: accuracy and personalisation."""
    from service.bench import personas

    chosen = tuple(algorithms.split(",")) if algorithms else personas.DEFAULT_ALGORITHMS
    record = personas.RECORDERS[recorder]
    _bench_output(personas.run(seed=seed, algorithms=chosen, record_fn=record), as_json, out)


@bench_app.command("sim")
def bench_sim(
    steps: int = 2000,
    scenario: str = "highway_straight",
    as_json: JsonOpt = False,
    out: Annotated[Path | None, typer.Option(help="Also write the JSON here.")] = None,
) -> None:
    """Steps per second: bare libsumo, session, WebSocket, REST, TraCI."""
    from service.bench import service_sim

    _bench_output(service_sim.run(scenario=scenario, steps=steps), as_json, out)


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
) -> None:
    """Throughput of N identical short jobs on 1 vs 2 workers."""
    from service.bench import jobs

    _bench_output(jobs.run(n, executor, kind=kind, ray_address=ray_address), as_json, out)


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


def main() -> None:
    app()


if __name__ == "__main__":
    main()
