"""``persona runs``: a finished run's replay bundle, and sumo-gui on it."""

from __future__ import annotations

import io
import shutil
import subprocess
import zipfile
from pathlib import Path
from typing import Annotated

import typer

from service.cli._common import JsonOpt, client, emit, err, resolve_id, run_client, runs_app

BUNDLE_CONFIG = "bundle.sumocfg"  # the name service.sim.replay gives it
DirOpt = Annotated[
    Path | None,
    typer.Option("--output", "-o", help="Directory for the bundle (default: ./RUN-bundle)."),
]


def _save_bundle(run: str, output: Path | None) -> tuple[str, Path]:
    c = client()
    job_id = resolve_id(c, "job", run)
    data = run_client(lambda: c.download_run_bundle(job_id))
    directory = output or Path(f"{job_id}-bundle")
    directory.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        for member in archive.infolist():  # the service's own flat zip: bare names only
            name = Path(member.filename).name
            if name and not member.is_dir():
                (directory / name).write_bytes(archive.read(member))
    return job_id, directory


def sumo_gui() -> str | None:
    """sumo-gui on PATH, else the one of the eclipse-sumo package."""
    found = shutil.which("sumo-gui")
    if found:
        return found
    try:
        import sumo  # eclipse-sumo
    except ImportError:
        return None
    candidate = Path(sumo.SUMO_HOME) / "bin" / "sumo-gui"
    return str(candidate) if candidate.is_file() else None


@runs_app.command("bundle")
def runs_bundle(run: str, output: DirOpt = None, as_json: JsonOpt = False) -> None:
    """Save a run's replay bundle (net, routes, FCD, metrics, bundle.sumocfg) into a directory."""
    job_id, directory = _save_bundle(run, output)
    config = directory / BUNDLE_CONFIG
    if as_json:
        emit({"run_id": job_id, "path": str(directory), "config": str(config)}, True)
    else:
        err.print(f"saved the bundle of {job_id} to {directory}; open it with:")
        typer.echo(f"sumo-gui -c {config}")


@runs_app.command("replay")
def runs_replay(
    run: str,
    output: DirOpt = None,
    launch: Annotated[bool, typer.Option(help="Start sumo-gui (else print the command).")] = True,
) -> None:
    """Download a run's bundle and open it in sumo-gui (where sumo-gui is installed; else
    print the exact command)."""
    _, directory = _save_bundle(run, output)
    config = directory / BUNDLE_CONFIG
    gui = sumo_gui()
    if gui is None or not launch:
        if gui is None:
            err.print("sumo-gui is not installed (pip install eclipse-sumo); then run:")
        typer.echo(f"{gui or 'sumo-gui'} -c {config}")
        return
    raise typer.Exit(subprocess.run([gui, "-c", str(config)], check=False).returncode)
