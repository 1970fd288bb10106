"""Finding the service and who you are: login, logout, health, scenarios, accounts, keys."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.table import Table

from service.cli._common import (
    JsonOpt,
    _plain,
    accounts_app,
    app,
    client,
    emit,
    err,
    keys_app,
    run_client,
)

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
