"""The ``persona`` command (typer + rich). ``--json`` prints machine-readable output.

One module per command group; ``_common`` holds the app and what every group shares. The
groups are imported here so that their commands are registered on ``app``."""

from __future__ import annotations

# Typer lists commands in the order they were registered, so this order is the order of
# `persona --help` (serve and worker first, then login ... scenarios, then train, evaluate, run).
# isort: off
from service.cli import serve as _serve  # noqa: F401
from service.cli import accounts as _accounts  # noqa: F401
from service.cli import drivers as _drivers  # noqa: F401
from service.cli import demos as _demos  # noqa: F401
from service.cli import sessions as _sessions  # noqa: F401
from service.cli import jobs as _jobs  # noqa: F401
from service.cli import runs as _runs  # noqa: F401
from service.cli import populations as _populations  # noqa: F401
from service.cli import bench as _bench  # noqa: F401
from service.cli._common import app
# isort: on

__all__ = ["app", "main"]


def main() -> None:
    app()
