"""Monomial bases phi(x, u) of the Q-function, from the client's controller runtime.

:mod:`persona_client.runtime.basis` is the one implementation (numpy, or torch tensors while
the inner loop differentiates through it): a deployed controller evaluates its argmin policy
there with numpy alone, and the learning library trains with the same functions.
"""

from __future__ import annotations

from persona_client.runtime import basis as _runtime
from persona_client.runtime.basis import *  # noqa: F403 - the one implementation

__all__ = _runtime.__all__
