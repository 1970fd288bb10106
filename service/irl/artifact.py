"""The controller artifact, from the client's controller runtime.

:mod:`persona_client.runtime.artifact` holds the one reader and writer of the
``persona-controller`` format (``.npz`` with a JSON header, no pickle) and the numpy policy of
every controller kind, so a controller runs where only the client is installed; the learning
library builds its controllers with the same class.
"""

from __future__ import annotations

from persona_client.runtime.artifact import (
    FORMAT,
    KINDS,
    READABLE_VERSIONS,
    VERSION,
    Controller,
    DelayedController,
)

__all__ = ["FORMAT", "KINDS", "READABLE_VERSIONS", "VERSION", "Controller", "DelayedController"]
