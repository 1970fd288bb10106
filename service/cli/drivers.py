"""``persona drivers``: the drivers of your account."""

from __future__ import annotations

from service.cli._common import (
    JsonOpt,
    client,
    drivers_app,
    emit,
    id_table,
    resolve_driver,
    run_client,
)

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
