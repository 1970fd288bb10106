"""Parts of the client that live in the server package, found through entry points.

The client distribution imports nothing of the server (``service``): what needs it (the local
SUMO back end of the environments) is declared by the server package as an entry point and
loaded here by name. A source checkout that is on the
path but not installed has no entry-point metadata, so the server's documented module is the
fallback; without the server package the error says what to install.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import Any

__all__ = ["PluginMissing", "load_plugin"]

SERVER_PACKAGE_HINT = (
    "it comes with the Persona server package (`pip install persona-driving`, which brings SUMO)"
)


class PluginMissing(ImportError):
    """A part of the client that needs the server package, which is not installed."""


def load_plugin(group: str, name: str, fallback: str, what: str) -> Any:
    """The object entry point ``name`` of ``group`` names; else ``fallback``
    (``"module:attribute"``); :class:`PluginMissing` naming ``what`` when neither loads."""
    for entry in entry_points(group=group):
        if entry.name == name:
            return entry.load()
    module_name, _, attribute = fallback.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise PluginMissing(f"{what} is not available: {SERVER_PACKAGE_HINT} ({exc})") from exc
    return getattr(module, attribute)
