"""Running the service: ``persona serve`` (API, sessions, executor) and ``persona worker``."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from service.cli._common import (
    _settings_or_exit,
    app,
    err,
)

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
        # The cheapest of uvicorn's three WebSocket implementations per message in the
        # session stream's lock-step (docs/benchmarks.md, session 14); "auto" has picked it
        # since uvicorn 0.50.
        ws="websockets-sansio",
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
