"""The state features a Q-function's basis is built on, and their standardization, from the
client's controller runtime (:mod:`persona_client.runtime.standardize`, the one
implementation: a controller stores them and rebuilds its policy from them at drive time)."""

from __future__ import annotations

from persona_client.runtime import standardize as _runtime
from persona_client.runtime.standardize import *  # noqa: F403 - the one implementation

__all__ = _runtime.__all__
