"""The controller artifact: everything needed to compute u = h(x) with numpy alone.

Serialised as an ``.npz`` (a zip of ``.npy`` arrays, loaded with ``allow_pickle=False``) that
holds a JSON header (format, version, algorithm, theta with names and units, basis spec,
standardization, dynamics, limits) plus the numeric arrays (W, MLP layers). No pickle anywhere,
so loading a controller from an untrusted upload cannot execute code. An unknown format or
version is refused with ValueError.

Controller kinds:
  * "qpolicy" - GBIRL/ADHDP: u = argmin_u W . phi(z(x), v), a closed-form linear solve;
                optionally blended with the reward's IDM intent, u = w*u + (1-w)*a_IDM(x)
                (meta "blend": {"policy_weight": w, "intent": {v0, T, s0, a, b}}).
  * "idm"     - Intelligent Driver Model with stored parameters.
  * "krauss"  - SUMO's Krauss model (sigma 0) with stored parameters (v0, T, s0, a, b, bl) and
                the step it was fitted at (meta "krauss": {"step_s": dt}): GBIRL's controller
                for a driver whose data say overwhelmingly that they drive as Krauss does.
  * "mlp"     - behavioural cloning network (tanh MLP) exported as arrays.

Any kind may carry a reaction delay (meta "reaction_delay_s"): the policy maps what the driver
perceived that long ago to the acceleration now. ``act``/``act_batch`` are the memoryless policy
on one observation; closed loops drive it through :class:`DelayedController` (or
``simulate(..., delay=)``), which feeds it the delayed observations.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .basis import BasisSpec, BasisTables, Standardizer, argmin_u
from .delay import ObservationDelay, delay_steps
from .idm import idm_accel
from .krauss import KRAUSS_NAMES, krauss_accel
from .safety import safety_cap

__all__ = [
    "FORMAT",
    "KINDS",
    "READABLE_VERSIONS",
    "VERSION",
    "Controller",
    "DelayedController",
    "QPolicyParts",
]

FORMAT = "persona-controller"
# 2: optional qpolicy "blend" with the reward's intent; 3: optional "reaction_delay_s".
# A reader that ignored the delay would drive a different controller, hence the new version.
VERSION = 3
READABLE_VERSIONS = (1, 2, 3)
KINDS = ("qpolicy", "idm", "mlp", "krauss")
_HEADER_KEY = "__header__"


class _ActsOnOneState:
    """``act`` for one vehicle on top of a class's vectorised ``act_batch``."""

    def act_batch(
        self, gap: Any, speed: Any, leader_speed: Any, prev_accel: Any = 0.0
    ) -> np.ndarray:
        raise NotImplementedError

    def act(
        self,
        gap: float | None,
        speed: float,
        leader_speed: float | None,
        prev_accel: float = 0.0,
    ) -> float:
        """One state; ``None`` gap or leader speed means no leader."""
        g = np.nan if gap is None else gap
        vl = np.nan if leader_speed is None else leader_speed
        return float(self.act_batch(g, speed, vl, prev_accel)[0])


@dataclass(frozen=True)
class QPolicyParts:
    """The numbers a qpolicy controller's ``act_batch`` computes with, for code that computes
    the same action elsewhere (the server's compiled closed loop). Bounds are in standardized
    control units, as the policy's argmin takes them."""

    tables: BasisTables
    std: Standardizer
    W: np.ndarray  # (p,)
    v_lo: float
    v_hi: float
    safety: dict[str, float] | None
    free_road: tuple[float, float, float]  # s0, T and speed of the virtual leader
    blended: bool  # whether act_batch blends its output with an IDM intent itself


@dataclass
class Controller(_ActsOnOneState):
    """A learned (or baseline) car-following controller; one class for every algorithm."""

    algorithm: str
    kind: str
    parameters: dict[str, dict[str, Any]]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    limits: dict[str, float] = field(default_factory=lambda: {"max_accel": 3.0, "max_decel": 9.0})

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown controller kind {self.kind!r}; expected one of {KINDS}")
        self._compile()

    # ----------------------------------------------------------------- compile
    def _compile(self) -> None:
        self._tables: BasisTables | None = None
        if self.kind == "qpolicy":
            self._spec = BasisSpec.from_dict(self.meta["basis"])
            self._tables = self._spec.tables()
            self._std = Standardizer.from_dict(self.meta["standardization"])
            self._W = np.asarray(self.arrays["W"], float)
            if self._W.shape != (self._spec.size,):
                raise ValueError("W does not match the basis size")
            pb = self.meta.get("policy_box", {})
            lo = max(
                float(pb.get("min_accel", -self.limits["max_decel"])), -self.limits["max_decel"]
            )
            hi = min(float(pb.get("max_accel", self.limits["max_accel"])), self.limits["max_accel"])
            self._v_lo = np.array([lo]) / self._std.u_scale
            self._v_hi = np.array([hi]) / self._std.u_scale
            blend = self.meta.get("blend") or {}
            self._policy_weight = float(blend.get("policy_weight", 1.0))
            if not 0.0 <= self._policy_weight <= 1.0:
                raise ValueError("blend policy_weight must lie in [0, 1]")
            self._intent = (
                {k: float(blend["intent"][k]) for k in ("v0", "T", "s0", "a", "b")}
                if self._policy_weight < 1.0
                else None
            )
        elif self.kind == "idm":
            self._idm = {k: float(self.parameters[k]["value"]) for k in ("v0", "T", "s0", "a", "b")}
        elif self.kind == "krauss":
            self._krauss = {k: float(self.parameters[k]["value"]) for k in KRAUSS_NAMES}
            if not all(np.isfinite(x) and x > 0 for x in self._krauss.values()):
                raise ValueError("Krauss parameters must be finite and positive")
            self._krauss_step = float(self.meta["krauss"]["step_s"])
            if not 0.0 < self._krauss_step <= 1.0:
                raise ValueError("krauss step_s must lie in (0, 1] s")
        else:
            n = int(self.meta["layers"])
            self._layers = [
                (np.asarray(self.arrays[f"w{i}"], float), np.asarray(self.arrays[f"b{i}"], float))
                for i in range(n)
            ]
            self._in_mean = np.asarray(self.arrays["in_mean"], float)
            self._in_scale = np.asarray(self.arrays["in_scale"], float)
            self._out_scale = float(self.meta["out_scale"])
        saf = self.meta.get("safety")
        self._safety = (
            None
            if not saf
            else {"min_gap": float(saf["min_gap"]), "urgent_decel": float(saf["urgent_decel"])}
        )
        self.reaction_delay_s = float(self.meta.get("reaction_delay_s", 0.0))
        if not 0.0 <= self.reaction_delay_s <= 5.0:
            raise ValueError("reaction_delay_s must lie in [0, 5] s")
        free = self.meta.get("free_road", {})
        self._free_s0 = float(free.get("s0", 2.0))
        self._free_T = float(free.get("T", 1.5))
        self._free_v = float(free.get("v_free", 30.0))

    def qpolicy_parts(self) -> QPolicyParts:
        """What :meth:`act_batch` computes a qpolicy's action with."""
        if self.kind != "qpolicy" or self._tables is None:
            raise ValueError(f"a {self.kind} controller has no Q-policy")
        return QPolicyParts(
            self._tables,
            self._std,
            self._W,
            float(self._v_lo[0]),
            float(self._v_hi[0]),
            self._safety,
            (self._free_s0, self._free_T, self._free_v),
            self._intent is not None,
        )

    # ----------------------------------------------------------------- act
    def act_batch(
        self,
        gap: Any,
        speed: Any,
        leader_speed: Any,
        prev_accel: Any = 0.0,
    ) -> np.ndarray:
        """Vectorised policy; NaN gap (or leader speed) means no leader."""
        v = np.maximum(np.atleast_1d(np.asarray(speed, float)), 0.0)
        s = np.broadcast_to(np.atleast_1d(np.asarray(gap, float)), v.shape)
        vl = np.broadcast_to(np.atleast_1d(np.asarray(leader_speed, float)), v.shape)
        ap = np.broadcast_to(np.atleast_1d(np.asarray(prev_accel, float)), v.shape)
        free = ~np.isfinite(s) | ~np.isfinite(vl)
        if free.any():
            # No leader: follow a virtual leader at the driver's own desired gap moving at the
            # driver's free speed, which keeps polynomial / learned policies inside the state
            # region they were fitted on (a gap of 1e9 would not be).
            s = np.where(free, self._free_s0 + self._free_T * v, s)
            vl = np.where(free, self._free_v, vl)
        if self.kind == "qpolicy":
            assert self._tables is not None
            x = np.stack([s, v, vl, ap], axis=-1)
            z = self._std.z(x)
            vv = argmin_u(self._tables, self._W, z, self._v_lo, self._v_hi)
            u = self._std.u(vv)[:, 0]
            if self._intent is not None:
                pw = self._policy_weight
                u = pw * u + (1 - pw) * idm_accel(s, v, vl, self._intent, self.limits["max_decel"])
        elif self.kind == "idm":
            u = idm_accel(s, v, vl, self._idm, self.limits["max_decel"])
        elif self.kind == "krauss":
            u = krauss_accel(s, v, vl, self._krauss, self._krauss_step)
        else:
            h = (np.stack([s, v, vl, ap], axis=-1) - self._in_mean) / self._in_scale
            for i, (w, b) in enumerate(self._layers):
                h = h @ w + b
                if i < len(self._layers) - 1:
                    h = np.tanh(h)
            u = h[:, 0] * self._out_scale
        if self._safety is not None:
            u = safety_cap(s, v, vl, u, **self._safety)
        return np.clip(u, -self.limits["max_decel"], self.limits["max_accel"])

    def driven(self, dt: float) -> Controller | DelayedController:
        """What a closed loop of step ``dt`` should call: this controller, or, if it has a
        reaction delay, a :class:`DelayedController` (stateful: one per driven vehicle)."""
        steps = delay_steps(self.reaction_delay_s, dt)
        return DelayedController(self, steps) if steps else self

    # ----------------------------------------------------------------- io
    def header(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": VERSION,
            "algorithm": self.algorithm,
            "kind": self.kind,
            "parameters": self.parameters,
            "meta": self.meta,
            "limits": self.limits,
            "arrays": sorted(self.arrays),
        }

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        head = np.frombuffer(json.dumps(self.header(), sort_keys=True).encode(), dtype=np.uint8)
        payload: dict[str, Any] = {_HEADER_KEY: head}
        payload.update({k: np.asarray(v) for k, v in self.arrays.items()})
        np.savez(buf, **payload)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> Controller:
        try:
            npz = np.load(io.BytesIO(data), allow_pickle=False)
            files = set(npz.files)
        except Exception as exc:  # not a zip / npz at all
            raise ValueError(f"not a {FORMAT} artifact: {exc}") from exc
        if _HEADER_KEY not in files:
            raise ValueError(f"not a {FORMAT} artifact (no header)")
        try:
            head = json.loads(bytes(npz[_HEADER_KEY]).decode())
        except Exception as exc:
            raise ValueError(f"corrupt {FORMAT} header: {exc}") from exc
        if head.get("format") != FORMAT:
            raise ValueError(f"unknown controller format {head.get('format')!r}")
        if head.get("version") not in READABLE_VERSIONS:
            raise ValueError(f"unsupported {FORMAT} version {head.get('version')!r}")
        if head.get("kind") not in KINDS:
            raise ValueError(f"unknown controller kind {head.get('kind')!r}")
        arrays = {k: np.array(npz[k]) for k in head.get("arrays", [])}
        return cls(
            algorithm=head["algorithm"],
            kind=head["kind"],
            parameters=head["parameters"],
            arrays=arrays,
            meta=head["meta"],
            limits=head["limits"],
        )

    def save(self, path: str | os.PathLike[str]) -> None:
        with open(path, "wb") as f:
            f.write(self.to_bytes())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Controller:
        with open(path, "rb") as f:
            return cls.from_bytes(f.read())


class DelayedController(_ActsOnOneState):
    """A controller driving one vehicle (or one fixed batch) with its reaction delay.

    Every ``act``/``act_batch`` call is one closed-loop step: the observation goes into the
    delay line and the controller acts on the one from ``steps`` steps before.
    ``reset()`` forgets what was seen (a driver who takes the wheel back starts afresh).
    """

    def __init__(self, controller: Controller, steps: int) -> None:
        self.controller = controller
        self.limits = controller.limits
        self.reaction_delay_s = 0.0  # already applied here; a closed loop must not add it again
        self._line = ObservationDelay(steps)

    def reset(self) -> None:
        self._line.reset()

    def act_batch(
        self, gap: Any, speed: Any, leader_speed: Any, prev_accel: Any = 0.0
    ) -> np.ndarray:
        return self.controller.act_batch(
            *self._line.delayed((gap, speed, leader_speed, prev_accel))
        )
