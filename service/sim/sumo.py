"""Starting SUMO: loading libsumo, the command line, and the one simulation a process may hold.

libsumo keeps one simulation per process and is not thread-safe, so a session
(:class:`service.sim.simulation.Simulation`) and a traffic run (:mod:`service.sim.traffic`)
both start SUMO through here: :func:`claim` refuses a second live simulation before it would
silently hijack the first. libsumo is imported lazily in :func:`load_libsumo` so that
importing this module never loads SUMO.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Sequence
from typing import Any, Protocol

from service.errors import SimulationError, SumoNotFound
from service.sim.scenarios import ScenarioInfo

__all__ = ["build_sumo_command", "claim", "load_libsumo", "start"]


class _Closable(Protocol):
    @property
    def closed(self) -> bool: ...


_ACTIVE: _Closable | None = None  # the one live simulation of this process


def load_libsumo() -> Any:
    try:
        # libsumo prints a pyarrow-version warning on stdout at import; keep stdout clean for
        # JSON-printing callers. (The worker never imports pyarrow, so the mismatch is moot.)
        with contextlib.redirect_stdout(io.StringIO()):
            import libsumo  # noqa: PLC0415 - deliberately lazy, see module docstring
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise SumoNotFound(
            f"libsumo is not importable ({exc}); install it with `pip install libsumo eclipse-sumo`"
        ) from exc
    return libsumo


def claim(owner: _Closable | None = None) -> None:
    """Refuse to start while another simulation of this process is open; ``owner`` (a
    session) becomes the live one until it reports ``closed``."""
    global _ACTIVE
    if _ACTIVE is not None and not _ACTIVE.closed:
        # libsumo has one simulation per process; a second start would silently hijack it.
        raise SimulationError(
            "a Simulation is already running in this process (libsumo allows one); close it "
            "or use service.sim.worker.SessionProcess"
        )
    if owner is not None:
        _ACTIVE = owner


def start(ts: Any, cmd: list[str], info: ScenarioInfo) -> None:
    """``ts.start(cmd)``, a refusal reported as the scenario failing to load."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            ts.start(cmd)
    except Exception as exc:
        raise SimulationError(f"SUMO failed to load scenario {info.name!r}: {exc}") from exc


def build_sumo_command(
    info: ScenarioInfo,
    *,
    step_length: float,
    seed: int,
    additional: Sequence[str] = (),
    binary: str = "sumo",
) -> list[str]:
    """The SUMO command line for a scenario (shared by sessions, traffic runs, benchmarks)."""
    cmd = [
        binary,
        "-n", str(info.net_file),
        "-r", ",".join(str(p) for p in info.route_files),
        "--step-length", repr(float(step_length)),
        "--seed", str(int(seed)),
        "--step-method.ballistic", "true",
        # Report collisions but keep simulating: the observation carries collision=true.
        "--collision.action", "warn",
        "--collision.check-junctions", "true",
        # Only physical overlap counts (SUMO's default would flag entering the minGap).
        "--collision.mingap-factor", "0",
        "--no-step-log", "true",
        "--no-warnings", "true",
        "--duration-log.disable", "true",
    ]  # fmt: skip
    adds = [*(str(p) for p in info.additional_files), *(str(a) for a in additional)]
    if adds:
        cmd += ["-a", ",".join(adds)]
    if info.leader is not None:
        # Replay harness: the initial gap/speed must be exactly what was asked, even when
        # SUMO would consider it unsafe (it is the recorded situation).
        cmd += ["--insertion-checks", "none"]
    return cmd
