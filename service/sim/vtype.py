"""The ego's SUMO vehicle type: which attributes a user may set, within which bounds, and the XML.

A persona's ``params`` and a session's ego options end up as attributes of one ``<vType>`` in
an additional file that SUMO loads. SUMO reads far more from such a file than car-following
parameters (an ``<edgeData file=...>`` element writes wherever it points), so nothing a user
sends may shape that file: every key must be one of the car-following attributes below, every
value a finite number inside the range SUMO accepts for it (narrowed to what a car can do), and
the file is written by an XML library, which escapes, never by string formatting.

Pure Python (no libsumo): the API validates requests with it before any SUMO starts, and the
worker checks again before it writes the file, so a request that skips the API is refused too.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = [
    "CAR_FOLLOW_MODELS",
    "PARAM_ALIASES",
    "VTYPE_PARAMS",
    "VTypeParam",
    "check_model",
    "check_params",
    "vtype_xml",
]

# SUMO's own car-following models that a persona may use (carFollowModel values).
CAR_FOLLOW_MODELS = ("IDM", "EIDM", "Krauss", "KraussPS", "ACC", "CACC", "W99", "Wiedemann")

# Friendly aliases (IDM notation) -> SUMO vType attributes.
PARAM_ALIASES = {"T": "tau", "a": "accel", "b": "decel", "s0": "minGap", "v0": "maxSpeed"}


@dataclass(frozen=True)
class VTypeParam:
    """One settable vType attribute: inclusive bounds, and whether it must be an integer."""

    low: float
    high: float
    integer: bool = False
    meaning: str = ""


# Bounds: SUMO's documented ranges, narrowed to what a road vehicle can do, so that a persona
# always loads and drives (SUMO refuses e.g. decel <= 0 only when the vehicle departs, long after
# the request was accepted).
VTYPE_PARAMS: dict[str, VTypeParam] = {
    # Shared by every model.
    "accel": VTypeParam(0.1, 10.0, meaning="maximum acceleration [m/s²]"),
    "decel": VTypeParam(0.1, 10.0, meaning="comfortable deceleration [m/s²]"),
    "emergencyDecel": VTypeParam(0.1, 15.0, meaning="maximum deceleration [m/s²]"),
    "apparentDecel": VTypeParam(0.1, 15.0, meaning="deceleration others assume [m/s²]"),
    "tau": VTypeParam(0.1, 10.0, meaning="desired time headway [s]"),
    "minGap": VTypeParam(0.0, 20.0, meaning="standstill gap [m]"),
    "maxSpeed": VTypeParam(1.0, 70.0, meaning="desired (maximum) speed [m/s]"),
    "speedFactor": VTypeParam(0.2, 2.0, meaning="multiplier of the lane's speed limit"),
    "sigma": VTypeParam(0.0, 1.0, meaning="driver imperfection (Krauss, IDM, EIDM)"),
    "actionStepLength": VTypeParam(0.0, 1.0, meaning="reaction interval [s]; 0 = every step"),
    # IDM / EIDM.
    "delta": VTypeParam(1.0, 10.0, meaning="acceleration exponent"),
    # SUMO reads it as a time: iterations per simulation step = step length / stepping
    # (MSCFModel_IDM: MAX2(1, int(TS / stepping + .5)); default 0.25 s).
    "stepping": VTypeParam(0.001, 10.0, meaning="internal integration step [s]"),
    # EIDM.
    "tPersDrive": VTypeParam(0.1, 20.0),
    "tPersEstimate": VTypeParam(0.1, 20.0),
    "treaction": VTypeParam(0.0, 3.0),
    "tpreview": VTypeParam(0.1, 20.0),
    "ccoolness": VTypeParam(0.0, 1.0),
    "jerkmax": VTypeParam(0.1, 20.0),
    "epsilonacc": VTypeParam(0.0, 10.0),
    "taccmax": VTypeParam(0.1, 10.0),
    "Mflatness": VTypeParam(0.1, 10.0),
    "Mbegin": VTypeParam(0.1, 10.0),
    "sigmaleader": VTypeParam(0.0, 1.0),
    "sigmagap": VTypeParam(0.0, 1.0),
    "sigmaerror": VTypeParam(0.0, 1.0),
    # ACC / CACC controller gains.
    "speedControlGain": VTypeParam(-5.0, 5.0),
    "gapClosingControlGainSpeed": VTypeParam(-5.0, 5.0),
    "gapClosingControlGainSpace": VTypeParam(-5.0, 5.0),
    "gapControlGainSpeed": VTypeParam(-5.0, 5.0),
    "gapControlGainSpace": VTypeParam(-5.0, 5.0),
    "collisionAvoidanceGainSpeed": VTypeParam(-5.0, 5.0),
    "collisionAvoidanceGainSpace": VTypeParam(-5.0, 5.0),
    # Wiedemann 99 (cc1..cc9) and Wiedemann 74.
    "cc1": VTypeParam(0.0, 10.0),
    "cc2": VTypeParam(0.0, 30.0),
    "cc3": VTypeParam(-30.0, 0.0),
    "cc4": VTypeParam(-5.0, 0.0),
    "cc5": VTypeParam(0.0, 5.0),
    "cc6": VTypeParam(0.0, 30.0),
    "cc7": VTypeParam(0.0, 5.0),
    "cc8": VTypeParam(0.0, 10.0),
    "cc9": VTypeParam(0.0, 10.0),
    "security": VTypeParam(0.0, 10.0),
    "estimation": VTypeParam(0.0, 10.0),
}

_MAX_PARAMS = len(VTYPE_PARAMS)


def check_model(model: Any) -> str:
    """The car-following model name, or ValueError naming the choices."""
    if not isinstance(model, str) or model not in CAR_FOLLOW_MODELS:
        raise ValueError(
            f"unknown car-following model {model!r}; use one of " + ", ".join(CAR_FOLLOW_MODELS)
        )
    return model


def check_params(params: Mapping[Any, Any] | None) -> dict[str, float | int]:
    """Validated vType attributes (aliases resolved), or ValueError naming the first bad one.

    Keys must be known attributes (or their aliases), values finite numbers (booleans refused)
    inside the attribute's bounds.
    """
    if params is None:
        return {}
    if not isinstance(params, Mapping):
        raise ValueError("params must be an object of vType attributes")
    if len(params) > _MAX_PARAMS:
        raise ValueError(f"at most {_MAX_PARAMS} parameters")
    out: dict[str, float | int] = {}
    for key, value in params.items():
        name = PARAM_ALIASES.get(key, key) if isinstance(key, str) else key
        spec = VTYPE_PARAMS.get(name) if isinstance(name, str) else None
        if spec is None:
            shown = key if isinstance(key, str) and len(key) <= 40 else f"{str(key)[:40]}..."
            raise ValueError(
                f"unknown vType parameter {shown!r}; allowed: "
                + ", ".join([*PARAM_ALIASES, *VTYPE_PARAMS])
            )
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"parameter {name!r} must be a number")
        number = float(value)
        if not math.isfinite(number) or not spec.low <= number <= spec.high:
            raise ValueError(
                f"parameter {name!r} must lie in [{spec.low:g}, {spec.high:g}], got {value!r}"
            )
        if spec.integer:
            if number != int(number):
                raise ValueError(f"parameter {name!r} must be an integer")
            out[name] = int(number)
        else:
            out[name] = number
    return out


def vtype_xml(attrs: Mapping[str, Any]) -> str:
    """An ``<additional>`` file holding one ``<vType>`` with ``attrs`` (escaped by ElementTree).

    ``attrs`` holds the service's own attributes (id, vClass, ...) and validated parameters;
    every key is checked to be a plain XML name, so no caller can add an element.
    """
    root = ET.Element("additional")
    vtype = ET.SubElement(root, "vType")
    for key, value in attrs.items():
        if not (isinstance(key, str) and key.isascii() and key.isalnum()):
            raise ValueError(f"not a vType attribute name: {key!r}")
        vtype.set(key, repr(float(value)) if isinstance(value, float) else str(value))
    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"
