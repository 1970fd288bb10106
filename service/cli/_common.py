"""What every command shares: the top-level app and its groups, the global options, the
client, output (``--json`` or rich), one-line errors, and id/name resolution."""

from __future__ import annotations

import json
import re
import sys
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
runs_app = typer.Typer(help="Finished runs: their SUMO replay bundle.", no_args_is_help=True)
population_app = typer.Typer(
    help="Population models (a prior for new drivers): train, list, show, delete.",
    no_args_is_help=True,
)
app.add_typer(drivers_app, name="drivers")
app.add_typer(demos_app, name="demos")
app.add_typer(sessions_app, name="sessions")
app.add_typer(jobs_app, name="jobs")
app.add_typer(accounts_app, name="accounts")
app.add_typer(keys_app, name="keys")
app.add_typer(bench_app, name="bench")
app.add_typer(controllers_app, name="controllers")
app.add_typer(artifacts_app, name="artifacts")
app.add_typer(runs_app, name="runs")
app.add_typer(population_app, name="population")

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
KINDS = {
    "drv": "driver",
    "dem": "demonstration",
    "ctl": "controller",
    "job": "job",
    "pop": "population model",
}
PAGE = 1000  # the service's largest page


def _all_ids(c: Any, prefix: str) -> list[str]:
    listing = {
        "drv": lambda offset: c.list_drivers(offset=offset, limit=PAGE),
        "dem": lambda offset: c.list_demonstrations(offset=offset, limit=PAGE),
        "ctl": lambda offset: c.controllers(offset=offset, limit=PAGE),
        "job": lambda offset: c.jobs(offset=offset, limit=PAGE),
        "pop": lambda offset: c.populations(offset=offset, limit=PAGE),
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


def resolve_population(c: Any, value: str) -> str:
    """``default`` (the shipped model), or a population model's id or unique prefix."""
    if value.strip() in ("default", "pop_default"):
        return "default"
    return resolve_id(c, "pop", value)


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
