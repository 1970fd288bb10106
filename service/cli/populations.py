"""``persona population``: population models, the prior a new driver's fit starts from."""

from __future__ import annotations

from typing import Annotated, Any

import typer
from rich.table import Table

from service.cli._common import (
    JsonOpt,
    client,
    console,
    emit,
    fail,
    id_table,
    population_app,
    resolve_driver,
    resolve_population,
    run_client,
)
from service.cli.jobs import watch_job


def _model_id(c: Any, value: str) -> str:
    ref = resolve_population(c, value)
    return "pop_default" if ref == "default" else ref


@population_app.command("train")
def population_train(
    name: Annotated[str | None, typer.Option(help="The model's name.")] = None,
    driver: Annotated[
        list[str] | None,
        typer.Option(
            "--driver",
            help="A driver's name or id (repeat); default: every driver with demonstrations.",
        ),
    ] = None,
    wait: Annotated[bool, typer.Option("--wait", help="Follow the job to its end.")] = False,
    idempotency_key: Annotated[str | None, typer.Option(help="Idempotency-Key header.")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Learn a population model from your drivers' demonstrations (a background job)."""
    c = client()
    driver_ids = [resolve_driver(c, d) for d in driver] if driver else None
    job = run_client(lambda: c.create_population(name, driver_ids, idempotency_key=idempotency_key))
    if not wait:
        emit(job, as_json, text=job.id)
        return
    finished = run_client(lambda: watch_job(c, job.id, quiet=as_json))
    if as_json:
        emit(finished, True)
    if finished["status"] != "succeeded":
        if as_json:
            raise typer.Exit(1)
        fail(f"job {finished['id']} {finished['status']}: {finished.get('error') or ''}")
    result = finished["result"]
    if not as_json:
        console.print(
            f"population {result['population_id']} "
            f"({result['drivers']} drivers, {result['samples']} samples)",
            markup=False,
            highlight=False,
        )


@population_app.command("list")
def population_list(as_json: JsonOpt = False) -> None:
    result = run_client(lambda: client().populations(limit=1000))
    table = id_table("id", "name", "drivers", "samples", "created")
    for p in result.data:
        name = f"{p.name} (shipped, read-only)" if p.read_only else p.name
        table.add_row(p.id, name, str(p.drivers), str(p.samples), str(p.created_at)[:19])
    emit(result, as_json, table)


@population_app.command("show")
def population_show(population: str, as_json: JsonOpt = False) -> None:
    """A model's drivers, samples, sources and its prior per IDM parameter."""
    c = client()
    shown = run_client(lambda: c.population(_model_id(c, population)))
    if as_json:
        emit(shown, True)
        return
    console.print(
        f"{shown.id}  {shown.name}\n{shown.drivers} drivers, {shown.samples} samples, "
        f"created {str(shown.created_at)[:19]}"
        + ("\nsources: " + "; ".join(shown.sources) if shown.sources else ""),
        markup=False,
        highlight=False,
    )
    pooled = shown.meta.get("pooled")
    if isinstance(pooled, dict):  # what the model's check chose, by how much data a driver has
        for row in pooled.get("by_length") or []:
            console.print(
                f"with up to {float(row['up_to_s']):.0f} s of data: "
                + _prior_named(row["centre"] == "pooled", float(row["strength"])),
                markup=False,
                highlight=False,
            )
        console.print(
            ("with more: " if pooled.get("by_length") else "")
            + _prior_named(bool(pooled.get("chosen")), float(pooled.get("strength", 0.0))),
            markup=False,
            highlight=False,
        )
    table = Table("parameter", "centre", "width (log)")
    for parameter, prior in shown.prior.items():
        table.add_row(parameter, f"{prior.centre:.4g}", f"{prior.width:.3g}")
    console.print(table)


def _prior_named(replaces: bool, strength: float) -> str:
    """The intent's prior a driver gets, in words."""
    if replaces:
        return f"the population's own IDM as the intent's prior (strength {strength:g})"
    return "the textbook IDM as the intent's prior"


@population_app.command("delete")
def population_delete(population: str, as_json: JsonOpt = False) -> None:
    """Delete one of your population models (controllers keep naming it in their lineage)."""
    c = client()
    population_id = _model_id(c, population)
    run_client(lambda: c.delete_population(population_id))
    if as_json:
        emit({"deleted": population_id}, True)
