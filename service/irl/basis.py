"""Monomial bases phi(x, u) of the Q-function, from the client's controller runtime.

:mod:`persona_client.runtime.basis` is the one implementation (numpy, or torch tensors while
the inner loop differentiates through it): a deployed controller evaluates its argmin policy
there with numpy alone, and the learning library trains with the same functions.
"""

from __future__ import annotations

from persona_client.runtime.basis import (
    BOX_MODES,
    IDM_INTENT_KEYS,
    TRANSFORMS,
    BasisSpec,
    BasisTables,
    Standardizer,
    argmin_u,
    control_monomials,
    features,
    grad_u,
    q_coefficients,
    state_monomials,
    state_transform,
)

__all__ = [
    "BOX_MODES",
    "IDM_INTENT_KEYS",
    "TRANSFORMS",
    "BasisSpec",
    "BasisTables",
    "Standardizer",
    "argmin_u",
    "control_monomials",
    "features",
    "grad_u",
    "q_coefficients",
    "state_monomials",
    "state_transform",
]
