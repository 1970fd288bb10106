"""The state features a Q-function's basis is built on, and their standardization, from the
client's controller runtime (:mod:`persona_client.runtime.standardize`, the one
implementation: a controller stores them and rebuilds its policy from them at drive time)."""

from __future__ import annotations

from persona_client.runtime.standardize import (
    IDM_INTENT_KEYS,
    TRANSFORMS,
    Standardizer,
    state_transform,
)

__all__ = ["IDM_INTENT_KEYS", "TRANSFORMS", "Standardizer", "state_transform"]
