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
    resolve_ids,
    run_client,
)

# Demonstrations --------------------------------------------------------------------------------


IMPORT_FORMATS = ("csv", "parquet", "json", "minari")


@demos_app.command("import")
def demos_import(
    file: Path,
    format: Annotated[
        str | None,
        typer.Option(help="csv | parquet | json | minari (default: from the file name)"),
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Import a multi-driver car-following file: one driver per driver_id, one demonstration
    per episode_id. Episodes a driver already has (the same content) are not stored twice.
    With --format minari, FILE is a Minari dataset (its directory, or the zip a download
    gives): one demonstration per episode."""
    if format is not None and format not in IMPORT_FORMATS:
        fail(f"unknown format {format!r}: supported formats are {', '.join(IMPORT_FORMATS)}")
    data: bytes | Path = file
    if format == "minari" or (format is None and file.is_dir()):
        data, format = _minari_zip(file), "minari"
    elif format is None and file.suffix.lower() == ".zip":
        format = "minari"
    result = run_client(lambda: client().import_demonstrations(data, format=format))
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


def _minari_zip(path: Path) -> bytes:
    """A Minari dataset given as a zip file, its directory (the one holding ``data/``) or a
    datasets root holding exactly one dataset, as the zip the import route reads."""
    from service.domain.minari_format import zip_dataset

    if path.is_file():
        return path.read_bytes()
    if not path.is_dir():
        fail(f"no such file or directory: {path}")
    found = sorted(p.parent.parent for p in path.glob("**/data/metadata.json"))
    if len(found) != 1:
        fail(
            f"{path} is not a Minari dataset: expected one DATASET/data/metadata.json "
            f"inside, found {len(found)}"
        )
    return zip_dataset(found[0], found[0].parent)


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


DEMO_FORMATS = ("parquet", "csv", "minari")
DEFAULT_DATASET_ID = "persona/demonstrations-v0"


def _check_format(format: str) -> None:
    if format not in DEMO_FORMATS:
        fail(f"unknown format {format!r}: supported formats are {', '.join(DEMO_FORMATS)}")


def _download_demo(demo_id: str, output: Path | None, format: str, as_json: bool) -> None:
    _check_format(format)
    c = client()
    demo_id = resolve_id(c, "dem", demo_id)
    data = c.download_demonstration(demo_id, format)
    suffix = "zip" if format == "minari" else format
    output = output or Path(f"{demo_id}.{suffix}")
    if output.is_dir():
        output = output / f"{demo_id}.{suffix}"
    output.write_bytes(data)
    if as_json:
        emit({"demonstration_id": demo_id, "path": str(output), "bytes": len(data)}, True)
    else:
        err.print(f"wrote {len(data)} bytes to {output}")


def _export_minari(demo_ids: list[str], root: Path, dataset_id: str, as_json: bool) -> None:
    """Several demonstrations as one Minari dataset under ``root`` (a MINARI_DATASETS_PATH)."""
    from service.domain import demo_format, minari_format

    c = client()
    episodes = []
    names: dict[str, str] = {}
    for demo_id in resolve_ids(c, "dem", demo_ids):
        demo = c.get_demonstration(demo_id)
        if demo.driver_id not in names:
            names[demo.driver_id] = c.get_driver(demo.driver_id).name
        frame = demo_format.from_parquet(c.download_demonstration(demo_id, "parquet"))
        episodes.append(
            minari_format.episode(
                frame,
                driver_name=names[demo.driver_id],
                name=demo.name or demo.id,
                demonstration_id=demo.id,
                meta=demo.meta,
            )
        )
    directory = minari_format.write_dataset(root, dataset_id, episodes)
    if as_json:
        emit({"dataset_id": dataset_id, "path": str(directory), "episodes": len(episodes)}, True)
    else:
        err.print(
            f"wrote Minari dataset {dataset_id} ({len(episodes)} episodes) to {directory}; "
            f"load it with MINARI_DATASETS_PATH={root} and minari.load_dataset({dataset_id!r})"
        )


@demos_app.command("export")
def demos_export(
    demo_ids: Annotated[list[str], typer.Argument(help="One or more demonstrations.")],
    output: Annotated[
        Path,
        typer.Option(
            "--output",
            "-o",
            help="File to write (minari, or several demonstrations: a directory).",
        ),
    ],
    format: Annotated[str, typer.Option(help="parquet | csv | minari")] = "parquet",
    dataset_id: Annotated[
        str, typer.Option(help="Minari dataset id (minari only).")
    ] = DEFAULT_DATASET_ID,
    as_json: JsonOpt = False,
) -> None:
    """Export demonstrations as Parquet, CSV, or one Minari dataset: with --format minari,
    OUTPUT is the datasets root (MINARI_DATASETS_PATH) and the dataset is written to
    OUTPUT/DATASET_ID."""
    _check_format(format)
    if format == "minari":
        _export_minari(demo_ids, output, dataset_id, as_json)
        return
    if len(demo_ids) > 1:
        output.mkdir(parents=True, exist_ok=True)
    for demo_id in demo_ids:
        _download_demo(demo_id, output, format, as_json)


@demos_app.command("download")
def demos_download(
    demo_id: str,
    output: Annotated[
        Path | None, typer.Option("--output", "-o", help="File or directory (default: ID.FORMAT).")
    ] = None,
    format: Annotated[str, typer.Option(help="parquet | csv | minari (a zip)")] = "parquet",
    as_json: JsonOpt = False,
) -> None:
    """Download a demonstration as Parquet (its stored bytes), CSV or a zipped Minari dataset."""
    _download_demo(demo_id, output, format, as_json)


@demos_app.command("delete")
def demos_delete(demo_id: str, as_json: JsonOpt = False) -> None:
    c = client()
    demo_id = resolve_id(c, "dem", demo_id)
    c.delete_demonstration(demo_id)
    if as_json:
        emit({"deleted": demo_id}, True)
