"""The ``persona`` command (typer + rich). ``--json`` prints machine-readable output."""

from __future__ import annotations

import json
import os
import re
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table
from typer._click import ClickException
from typer._click import Context as ClickContext
from typer.core import TyperGroup


class CliError(Exception):
    """A user's mistake the CLI explains in one line (exit code 1, no traceback)."""


class PersonaGroup(TyperGroup):
    """The top-level command: every error that is not a bug in the CLI ends as one line
    ``error: ...`` on stderr with exit code 1; ``persona --debug ...`` shows tracebacks."""

    def invoke(self, context: ClickContext) -> Any:
        try:
            return super().invoke(context)
        except (typer.Exit, typer.Abort, ClickException):
            raise
        except KeyboardInterrupt:
            # The job (if one was being watched) goes on: only the watching stops.
            err.print("interrupted", markup=False, highlight=False)
            raise typer.Exit(130) from None
        except Exception as exc:
            if ctx.debug:
                raise
            err.print(f"error: {one_line(exc)}", markup=False, highlight=False, soft_wrap=True)
            raise typer.Exit(1) from None


def one_line(exc: BaseException) -> str:
    """A user-facing sentence for an exception (pydantic's errors shortened to loc: msg)."""
    from pydantic import ValidationError as PydanticValidationError

    if isinstance(exc, PydanticValidationError):
        return "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or 'input'}: {e['msg']}" for e in exc.errors()
        )
    if isinstance(exc, FileNotFoundError):
        return f"no such file: {exc.filename}"
    if isinstance(exc, IsADirectoryError | PermissionError):
        return f"cannot read {exc.filename}: {exc.strerror}"
    if isinstance(exc, CliError):
        return str(exc)
    from persona_client import PersonaError

    if isinstance(exc, PersonaError):
        return " ".join(str(exc).split())
    name = type(exc).__name__
    return f"{name}: {' '.join(str(exc).split())} (run `persona --debug ...` for the traceback)"


app = typer.Typer(
    cls=PersonaGroup,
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
controllers_app = typer.Typer(
    help="Trained controllers: list, show, download, activate, delete.", no_args_is_help=True
)
artifacts_app = typer.Typer(help="Files that jobs produced (plots, FCD).", no_args_is_help=True)
app.add_typer(drivers_app, name="drivers")
app.add_typer(demos_app, name="demos")
app.add_typer(sessions_app, name="sessions")
app.add_typer(jobs_app, name="jobs")
app.add_typer(accounts_app, name="accounts")
app.add_typer(keys_app, name="keys")
app.add_typer(bench_app, name="bench")
app.add_typer(controllers_app, name="controllers")
app.add_typer(artifacts_app, name="artifacts")

console = Console()
err = Console(stderr=True)

JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON.")]


class Context:
    # None: PERSONA_URL, else the URL ``persona login`` stored, else the local default.
    url: str | None = None
    api_key: str | None = None
    data_dir: str | None = None
    debug: bool = False


ctx = Context()


@app.callback()
def main_options(
    url: Annotated[
        str | None,
        typer.Option(
            envvar="PERSONA_URL",
            help="Service URL (default: the one `persona login` stored, else "
            "http://127.0.0.1:8000).",
        ),
    ] = None,
    api_key: Annotated[str | None, typer.Option(envvar="PERSONA_API_KEY", help="API key.")] = None,
    data_dir: Annotated[
        str | None,
        typer.Option(envvar="PERSONA_DATA_DIR", help="Where a local service keeps its key."),
    ] = None,
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks of errors.")] = False,
) -> None:
    ctx.url, ctx.api_key, ctx.data_dir, ctx.debug = url, api_key, data_dir, debug


def client() -> Any:
    from persona_client import Client, Credentials, find_credentials

    if ctx.api_key:
        c = Client(ctx.url, api_key=ctx.api_key)
        given = "--api-key (or PERSONA_API_KEY)"
        c.credentials = Credentials(c.base_url, ctx.api_key, given, [given])
        return c
    credentials = find_credentials(ctx.url, ctx.data_dir)
    c = Client(credentials.url, api_key=credentials.api_key)
    c.credentials = credentials  # a 401 then says where keys were looked for
    return c


def emit(data: Any, as_json: bool, table: Table | None = None, text: str | None = None) -> None:
    if as_json:
        sys.stdout.write(json.dumps(_plain(data), indent=2, default=str) + "\n")
    elif table is not None:
        console.print(table)
    elif text is not None:
        console.print(text, soft_wrap=True)
    else:
        console.print_json(json.dumps(_plain(data), default=str))


def _plain(data: Any) -> Any:
    if hasattr(data, "model_dump"):
        return data.model_dump(mode="json")
    if isinstance(data, list):
        return [_plain(d) for d in data]
    return data


def run_client(fn: Any) -> Any:
    """Call the service; its errors end the command as one line (see PersonaGroup)."""
    return fn()


def fail(message: str) -> None:
    raise CliError(message)


# A full id: the kind's prefix and 16 hex digits (service.storage.models.new_id).
FULL_ID = re.compile(r"^[a-z]{3}_[0-9a-f]{16}$")
KINDS = {"drv": "driver", "dem": "demonstration", "ctl": "controller", "job": "job"}
PAGE = 1000  # the service's largest page


def _all_ids(c: Any, prefix: str) -> list[str]:
    listing = {
        "drv": lambda offset: c.list_drivers(offset=offset, limit=PAGE),
        "dem": lambda offset: c.list_demonstrations(offset=offset, limit=PAGE),
        "ctl": lambda offset: c.controllers(offset=offset, limit=PAGE),
        "job": lambda offset: c.jobs(offset=offset, limit=PAGE),
    }[prefix]
    ids: list[str] = []
    while True:
        page = listing(len(ids))
        ids += [str(item.id) for item in page.data]
        if not page.data or len(ids) >= page.count:
            return ids


def resolve_id(c: Any, prefix: str, value: str) -> str:
    """A full id as given; else the one id of this kind that starts with ``value`` (with or
    without the kind's prefix, like git's abbreviated hashes). None or several is an error."""
    value = value.strip()
    if FULL_ID.match(value):
        return value
    if not value:
        fail(f"an empty {KINDS[prefix]} id")
    wanted = value if value.startswith(f"{prefix}_") else f"{prefix}_{value}"
    matches = [i for i in _all_ids(c, prefix) if i.startswith(wanted)]
    if not matches:
        fail(f"no {KINDS[prefix]} id starts with {value!r}")
    if len(matches) > 1:
        shown = ", ".join(matches[:5]) + (", ..." if len(matches) > 5 else "")
        fail(f"{value!r} is ambiguous: {len(matches)} {KINDS[prefix]}s match ({shown})")
    return matches[0]


def resolve_ids(c: Any, prefix: str, values: list[str]) -> list[str]:
    return [resolve_id(c, prefix, v) for v in values]


def resolve_driver(c: Any, driver: str) -> str:
    """A driver id (or a unique prefix of one), or the name of one of the account's drivers."""
    if FULL_ID.match(driver) and driver.startswith("drv_"):
        return driver
    named = [d for d in c.list_drivers(limit=PAGE).data if d.name == driver]
    if len(named) == 1:
        return str(named[0].id)
    if len(named) > 1:  # only drivers from before names were unique
        fail(f"{len(named)} drivers are named {driver!r}: use an id ({named[0].id}, ...)")
    if driver.startswith("drv_"):
        return resolve_id(c, "drv", driver)
    fail(f"no driver named {driver!r} (see `persona drivers list`)")
    return ""  # unreachable: fail raised


def parse_params(values: list[str]) -> dict[str, float]:
    params = {}
    for item in values:
        key, sep, value = item.partition("=")
        if not sep or not key:
            fail(f"--param {item!r}: use NAME=VALUE, e.g. tau=1.5")
        try:
            params[key] = float(value)
        except ValueError:
            fail(f"--param {item!r}: {value!r} is not a number")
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


def id_table(*columns: str) -> Table:
    """A table whose first column holds ids: never wrapped or cut, so they can be pasted."""
    table = Table()
    table.add_column(columns[0], no_wrap=True, min_width=20)
    for column in columns[1:]:
        table.add_column(column)
    return table


# Finding the service ---------------------------------------------------------------------------


@app.command()
def login(
    url: Annotated[str, typer.Argument(help="The service, e.g. http://127.0.0.1:8000")],
    key: Annotated[
        str | None, typer.Option("--key", help="API key (asked for when not given).")
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Check a key against URL (GET /v1/me) and store both in your config file (0600)."""
    from persona_client import Client, write_config

    if key is None:
        key = typer.prompt("API key", hide_input=True)
    key = key.strip()
    with Client(url, api_key=key) as c:
        who = c.me()
    path = write_config(c.base_url, key)
    emit(
        {"url": c.base_url, "config": str(path), "account": _plain(who)},
        as_json,
        text=f"logged in to {c.base_url} as {who.account.name}; key stored in {path}",
    )


@app.command()
def logout(as_json: JsonOpt = False) -> None:
    """Forget the URL and key that `persona login` stored."""
    from persona_client import config_path, remove_config

    removed = remove_config()
    emit(
        {"removed": removed, "config": str(config_path())},
        as_json,
        text=f"removed {config_path()}" if removed else "no stored login",
    )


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
    table = id_table("id", "name", "current controller", "created")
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
def drivers_delete(driver: str, as_json: JsonOpt = False) -> None:
    """Delete a driver with everything learned from them."""
    c = client()
    driver_id = resolve_driver(c, driver)
    c.delete_driver(driver_id)
    if as_json:
        emit({"deleted": driver_id}, True)


# Demonstrations --------------------------------------------------------------------------------


@demos_app.command("import")
def demos_import(file: Path, as_json: JsonOpt = False) -> None:
    """Import a multi-driver car-following file: one driver per driver_id, one demonstration
    per episode_id. Episodes a driver already has (the same content) are not stored twice."""
    result = run_client(lambda: client().import_demonstrations(file))
    if as_json:
        emit(result, True)
        return
    table = Table("driver", "driver id", "demonstrations")
    table.columns[1].no_wrap = True
    for item in result.drivers:
        table.add_row(item.driver.name, item.driver.id, str(len(item.demonstrations)))
    console.print(table)
    already = result.count - result.new
    console.print(
        f"{result.count} demonstrations: {result.new} new"
        + (f", {already} already stored (not copied)" if already else "")
    )


@demos_app.command("upload")
def demos_upload(driver: str, file: Path, name: str = "", as_json: JsonOpt = False) -> None:
    """Upload one demonstration (CSV, Parquet or JSON) for a driver."""
    from persona_client import ValidationError

    c = client()
    driver_id = resolve_driver(c, driver)
    try:
        result = c.upload_demonstration(driver_id, file, name=name)
    except ValidationError as exc:
        if "driver_id/episode_id" in str(exc.detail):
            fail(
                f"{file} has driver_id/episode_id columns (several drivers or episodes): "
                f"import it with `persona demos import {file}`"
            )
        raise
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
    params = parse_params(param or [])  # a typo fails before anything is sent
    c = client()
    result = run_client(
        lambda: c.record_persona(
            resolve_driver(c, driver),
            model=model,
            params=params,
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
    table = id_table("id", "driver", "name", "source", "rows", "duration [s]")
    table.columns[1].no_wrap = True
    for d in result.data:
        table.add_row(d.id, d.driver_id, d.name, d.source, str(d.rows), f"{d.duration_s:.1f}")
    emit(result, as_json, table)


@demos_app.command("show")
def demos_show(demo_id: str, as_json: JsonOpt = False) -> None:
    c = client()
    emit(c.get_demonstration(resolve_id(c, "dem", demo_id)), as_json)


DEMO_FORMATS = ("parquet", "csv")


def _download_demo(demo_id: str, output: Path | None, format: str, as_json: bool) -> None:
    if format not in DEMO_FORMATS:
        fail(f"unknown format {format!r}: use {' or '.join(DEMO_FORMATS)}")
    c = client()
    demo_id = resolve_id(c, "dem", demo_id)
    data = c.download_demonstration(demo_id, format)
    output = output or Path(f"{demo_id}.{format}")
    if output.is_dir():
        output = output / f"{demo_id}.{format}"
    output.write_bytes(data)
    if as_json:
        emit({"demonstration_id": demo_id, "path": str(output), "bytes": len(data)}, True)
    else:
        err.print(f"wrote {len(data)} bytes to {output}")


@demos_app.command("export")
def demos_export(
    demo_id: str,
    output: Annotated[Path, typer.Option("--output", "-o", help="File to write.")],
    format: Annotated[str, typer.Option(help="parquet | csv")] = "parquet",
    as_json: JsonOpt = False,
) -> None:
    _download_demo(demo_id, output, format, as_json)


@demos_app.command("download")
def demos_download(
    demo_id: str,
    output: Annotated[
        Path | None, typer.Option("--output", "-o", help="File or directory (default: ID.FORMAT).")
    ] = None,
    format: Annotated[str, typer.Option(help="parquet | csv")] = "parquet",
    as_json: JsonOpt = False,
) -> None:
    """Download a demonstration as Parquet (its stored bytes) or CSV."""
    _download_demo(demo_id, output, format, as_json)


@demos_app.command("delete")
def demos_delete(demo_id: str, as_json: JsonOpt = False) -> None:
    c = client()
    demo_id = resolve_id(c, "dem", demo_id)
    c.delete_demonstration(demo_id)
    if as_json:
        emit({"deleted": demo_id}, True)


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
    job = c.get_job(job_id)  # a wrong id is a 404 before any progress bar is drawn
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
) -> None:
    """The thesis's Van der Pol reproduction (Table 4)."""
    from service.bench import vdp

    _bench_output(vdp.run(plots=str(plots) if plots else None), as_json, out)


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

        result = realdata.run(data=str(data), limit=limit, seed=seed)
    _bench_output(result, as_json, out)


# The options of the benchmarks that choose a default on calibration data only.
DataOpt = Annotated[list[Path], typer.Option(help="Car-following CSV (repeat for several).")]
LimitOpt = Annotated[int | None, typer.Option(help="Episodes per file (random subset).")]
WorkersOpt = Annotated[int | None, typer.Option(help="Processes (default: one per core).")]
OutOpt = Annotated[Path | None, typer.Option(help="Also write the JSON here.")]


def _nested_bench(
    run: Callable[..., dict[str, Any]],
    data: list[Path],
    limit: int | None,
    seed: int,
    workers: int | None,
) -> dict[str, Any]:
    return run(
        [str(d) for d in data],
        limit=limit,
        seed=seed,
        workers=workers,
        progress=lambda m: print(m, file=sys.stderr, flush=True),
    )


@bench_app.command("margin")
def bench_margin(
    data: DataOpt,
    limit: LimitOpt = None,
    seed: int = 0,
    workers: WorkersOpt = None,
    as_json: JsonOpt = False,
    out: OutOpt = None,
) -> None:
    """GBIRL's selection margin chosen on calibration data only (nested time split)."""
    from service.bench import margin

    _bench_output(_nested_bench(margin.run, data, limit, seed, workers), as_json, out)


@bench_app.command("intent-prior")
def bench_intent_prior(
    data: DataOpt,
    limit: LimitOpt = None,
    seed: int = 0,
    workers: WorkersOpt = None,
    as_json: JsonOpt = False,
    out: OutOpt = None,
) -> None:
    """The prior strength of GBIRL's IDM intent, chosen on calibration data only."""
    from service.bench import intent_prior

    _bench_output(_nested_bench(intent_prior.run, data, limit, seed, workers), as_json, out)


@bench_app.command("personas")
def bench_personas(
    recorder: Annotated[str, typer.Option(help="sumo (leader_replay) | numpy")] = "sumo",
    as_json: JsonOpt = False,
    out: Annotated[Path | None, typer.Option(help="Also write the JSON here.")] = None,
) -> None:
    """Three synthetic IDM personas: accuracy and personalisation."""
    from service.bench import personas

    _bench_output(personas.run(record_fn=personas.RECORDERS[recorder]), as_json, out)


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
) -> None:
    """Throughput of N identical short jobs on 1 vs 2 workers."""
    from service.bench import jobs

    _bench_output(jobs.run(n, executor, ray_address=ray_address), as_json, out)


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
