"""``drive()`` in a user's own SUMO: :mod:`persona_client.runtime.drive`, re-exported under the
name the server package's ``persona_client.sumo`` entry points declare."""

from __future__ import annotations

from persona_client.runtime import drive as _runtime
from persona_client.runtime.drive import *  # noqa: F403 - the one implementation

__all__ = _runtime.__all__
