"""``persona demos``: record, import, upload, list, show, export, delete demonstrations."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from service.cli._common import (
    JsonOpt,
    client,
    console,
    demos_app,
    emit,
    err,
    fail,
    id_table,
    parse_params,
    resolve_driver,
    resolve_id,
    run_client,
)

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
