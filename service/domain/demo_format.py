"""The demonstration format: parsing, validation and the canonical Parquet form.

Columns (SI units): required ``t`` [s], ``speed`` [m/s], ``gap`` [m, bumper to
bumper, empty when there is no leader], ``leader_speed`` [m/s]; optional ``accel``
[m/s², derived from speed when absent], ``throttle``, ``brake`` [0..1],
``requested_accel`` [m/s²], ``steer``, ``lane_index``, ``x``, ``y``, ``pos``,
``episode``. A multi-driver car-following CSV adds ``driver_id`` and
``episode_id``; :func:`split_multi_driver` cuts it into one table per episode.

A bad file is refused whole with a message naming the column and the first bad
row (0-based data row, as pandas counts it).

Rules that real data needs:

* **Standstill noise.** Speeds measured from video or GNSS wobble around zero
  (-0.3 m/s is seen in the Tucson ring data). Speeds down to
  ``-NEGATIVE_SPEED_TOLERANCE`` are kept exactly as recorded (a stored
  demonstration is never altered) and counted in the summary as
  ``negative_speed_rows``; the learning code clamps them to 0. Below that the
  file is refused.
* **Units.** A speed above ``MAX_SPEED`` (60 m/s = 216 km/h) is refused with a
  hint that the file is probably in km/h.
* **Time.** ``t`` must increase strictly and regularly (every step within 5 %
  of the median step) inside each episode; the step must lie in [0.01, 1] s.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from service.errors import InvalidDemonstration, PayloadTooLarge

REQUIRED = ("t", "speed", "gap", "leader_speed")
OPTIONAL = (
    "accel",
    "requested_accel",
    "throttle",
    "brake",
    "steer",
    "lane_index",
    "x",
    "y",
    "pos",
    "episode",
)
CANONICAL_ORDER = REQUIRED + OPTIONAL
MULTI_DRIVER_KEYS = ("driver_id", "episode_id")

NEGATIVE_SPEED_TOLERANCE = 1.0  # m/s
MAX_SPEED = 60.0  # m/s
MAX_ABS_ACCEL = 20.0  # m/s²
MIN_DT, MAX_DT = 0.01, 1.0
DT_TOLERANCE = 0.05
MIN_ROWS = 10


@dataclass(frozen=True)
class CanonicalDemonstration:
    """A validated demonstration: its table, canonical Parquet bytes and summary."""

    frame: pd.DataFrame
    parquet: bytes
    dt: float
    stats: dict[str, Any]

    @property
    def rows(self) -> int:
        return len(self.frame)

    @property
    def duration_s(self) -> float:
        return float(self.frame["t"].iloc[-1] - self.frame["t"].iloc[0])


def read_table(data: bytes, fmt: str) -> pd.DataFrame:
    """Parse an upload. ``fmt`` is ``csv``, ``parquet`` or ``json`` (records)."""
    try:
        if fmt == "csv":
            return pd.read_csv(io.BytesIO(data))
        if fmt == "parquet":
            return pq.read_table(io.BytesIO(data)).to_pandas()
        if fmt == "json":
            records = json.loads(data)
            if isinstance(records, dict) and "records" in records:
                records = records["records"]
            if not isinstance(records, list):
                raise InvalidDemonstration("JSON upload must be a list of records (one per row)")
            return pd.DataFrame.from_records(records)
    except InvalidDemonstration:
        raise
    except Exception as exc:  # the parsers raise many types; all mean "unreadable"
        raise InvalidDemonstration(f"could not read the file as {fmt}: {exc}") from exc
    raise InvalidDemonstration(f"unknown format {fmt!r}; use csv, parquet or json")


def guess_format(filename: str | None, content_type: str | None) -> str:
    name = (filename or "").lower()
    ctype = (content_type or "").lower()
    if name.endswith(".parquet") or "parquet" in ctype:
        return "parquet"
    if name.endswith(".json") or "json" in ctype:
        return "json"
    return "csv"


def split_multi_driver(frame: pd.DataFrame) -> Iterator[tuple[str, str, pd.DataFrame]]:
    """Yield ``(driver_id, episode_id, table)`` for a multi-driver car-following CSV."""
    missing = [c for c in MULTI_DRIVER_KEYS if c not in frame.columns]
    if missing:
        raise InvalidDemonstration(
            f"column {missing[0]!r} is missing: a multi-driver file needs driver_id and episode_id"
        )
    for (driver, episode), group in frame.groupby(list(MULTI_DRIVER_KEYS), sort=False):
        yield str(driver), str(episode), group.drop(columns=list(MULTI_DRIVER_KEYS))


def _first_bad(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _refuse(column: str, row: int, why: str) -> InvalidDemonstration:
    return InvalidDemonstration(f"column {column!r}, row {row}: {why}")


def validate(frame: pd.DataFrame, *, max_rows: int) -> CanonicalDemonstration:
    """Check a table against the format; return its canonical form or raise."""
    if len(frame) > max_rows:
        raise PayloadTooLarge(f"{len(frame)} rows is more than the limit of {max_rows}")
    missing = [c for c in REQUIRED if c not in frame.columns]
    if missing:
        raise InvalidDemonstration(
            f"column {missing[0]!r} is missing; required columns are {', '.join(REQUIRED)}"
        )
    if len(frame) < MIN_ROWS:
        raise InvalidDemonstration(f"{len(frame)} rows is too short; at least {MIN_ROWS} needed")
    frame = frame.reset_index(drop=True)
    known = [c for c in CANONICAL_ORDER if c in frame.columns]
    columns: dict[str, np.ndarray] = {}
    for name in known:
        try:
            values = pd.to_numeric(frame[name], errors="raise").to_numpy(dtype=np.float64)
        except (ValueError, TypeError):
            bad = pd.to_numeric(frame[name], errors="coerce").isna() & frame[name].notna()
            raise _refuse(name, _first_bad(bad.to_numpy()), "is not a number") from None
        columns[name] = values

    # Empty gap means "no leader"; then leader_speed may be empty as well.
    no_leader = np.isnan(columns["gap"])
    for name, values in columns.items():
        allowed_nan = no_leader if name in ("gap", "leader_speed") else np.zeros_like(no_leader)
        if name in ("lane_index", "x", "y", "pos", "steer", "throttle", "brake", "requested_accel"):
            allowed_nan = np.ones_like(no_leader)  # optional per row
        bad = (np.isnan(values) & ~allowed_nan) | np.isinf(values)
        if bad.any():
            row = _first_bad(bad)
            raise _refuse(name, row, f"value {values[row]} is not finite (NaN or inf)")
    if (np.isnan(columns["leader_speed"]) & ~no_leader).any():
        row = _first_bad(np.isnan(columns["leader_speed"]) & ~no_leader)
        raise _refuse("leader_speed", row, "is empty although there is a gap to a leader")

    episodes = columns.get("episode", np.zeros(len(frame)))
    t = columns["t"]
    steps = []
    for episode in np.unique(episodes):
        index = np.flatnonzero(episodes == episode)
        dt_all = np.diff(t[index])
        if (dt_all <= 0).any():
            row = int(index[1:][dt_all <= 0][0])
            raise _refuse("t", row, "time does not increase (it must be strictly increasing)")
        steps.append(dt_all)
    all_steps = np.concatenate(steps) if steps else np.array([])
    # Rounded: a median of float differences carries noise in the last digits (0.1000000000000014).
    dt = round(float(np.median(all_steps)), 9)
    if not MIN_DT <= dt <= MAX_DT:
        raise _refuse("t", 1, f"time step {dt:g} s is outside [{MIN_DT}, {MAX_DT}] s")
    for episode in np.unique(episodes):
        index = np.flatnonzero(episodes == episode)
        irregular = np.abs(np.diff(t[index]) - dt) > DT_TOLERANCE * dt
        if irregular.any():
            row = int(index[1:][irregular][0])
            raise _refuse("t", row, f"irregular time step (expected every {dt:g} s)")

    for name in ("speed", "leader_speed"):
        values = np.nan_to_num(columns[name], nan=0.0)
        if (values > MAX_SPEED).any():
            row = _first_bad(values > MAX_SPEED)
            raise _refuse(
                name,
                row,
                f"speed {values[row]:g} m/s is impossible; is the file in km/h? "
                "Speeds must be in m/s (divide km/h by 3.6)",
            )
        if (values < -NEGATIVE_SPEED_TOLERANCE).any():
            row = _first_bad(values < -NEGATIVE_SPEED_TOLERANCE)
            raise _refuse(
                name,
                row,
                f"negative speed {values[row]:g} m/s is beyond measurement noise "
                f"(-{NEGATIVE_SPEED_TOLERANCE} m/s)",
            )
    gap = columns["gap"]
    if (np.nan_to_num(gap, nan=0.0) < 0).any():
        row = _first_bad(np.nan_to_num(gap, nan=0.0) < 0)
        raise _refuse("gap", row, f"negative gap {gap[row]:g} m (bumper to bumper must be >= 0)")

    if "accel" not in columns:
        columns["accel"] = _derive_accel(columns["speed"], t, episodes)
    accel = columns["accel"]
    if (np.abs(accel) > MAX_ABS_ACCEL).any():
        row = _first_bad(np.abs(accel) > MAX_ABS_ACCEL)
        raise _refuse("accel", row, f"acceleration {accel[row]:g} m/s² is impossible")
    for name in ("throttle", "brake"):
        if name in columns:
            values = np.nan_to_num(columns[name], nan=0.0)
            if ((values < 0) | (values > 1)).any():
                raise _refuse(name, _first_bad((values < 0) | (values > 1)), "must lie in [0, 1]")

    ordered = {name: columns[name] for name in CANONICAL_ORDER if name in columns}
    canonical = pd.DataFrame(ordered)
    stats = summarize(canonical, dt)
    return CanonicalDemonstration(
        frame=canonical, parquet=to_parquet(canonical), dt=dt, stats=stats
    )


def _derive_accel(speed: np.ndarray, t: np.ndarray, episodes: np.ndarray) -> np.ndarray:
    """Forward difference a[k] = (v[k+1] - v[k]) / dt, so v[k+1] = v[k] + a[k]·dt holds."""
    accel = np.zeros_like(speed)
    for episode in np.unique(episodes):
        index = np.flatnonzero(episodes == episode)
        if len(index) > 1:
            diff = np.diff(speed[index]) / np.diff(t[index])
            accel[index[:-1]] = diff
            accel[index[-1]] = diff[-1]
    return accel


def to_parquet(frame: pd.DataFrame) -> bytes:
    """Canonical bytes: fixed column order, float64, no pandas metadata, zstd.

    The same table always gives the same bytes, so the sha256 of the bytes names
    the demonstration's content.
    """
    table = pa.Table.from_arrays(
        [pa.array(frame[c].to_numpy(dtype=np.float64), type=pa.float64()) for c in frame.columns],
        names=list(frame.columns),
    )
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="zstd", write_statistics=False, store_schema=False)
    return sink.getvalue()


def from_parquet(data: bytes) -> pd.DataFrame:
    return pq.read_table(io.BytesIO(data)).to_pandas()


def summarize(frame: pd.DataFrame, dt: float) -> dict[str, Any]:
    def describe(values: pd.Series) -> dict[str, float | None]:
        finite = values.dropna()
        if finite.empty:
            return {"mean": None, "std": None, "min": None, "max": None}
        return {
            "mean": round(float(finite.mean()), 6),
            "std": round(float(finite.std(ddof=0)), 6),
            "min": round(float(finite.min()), 6),
            "max": round(float(finite.max()), 6),
        }

    stats: dict[str, Any] = {
        name: describe(frame[name])
        for name in ("speed", "gap", "leader_speed", "accel")
        if name in frame
    }
    stats["rows"] = len(frame)
    stats["dt"] = dt
    stats["duration_s"] = float(frame["t"].iloc[-1] - frame["t"].iloc[0])
    stats["negative_speed_rows"] = int((frame["speed"] < 0).sum())
    stats["no_leader_rows"] = int(frame["gap"].isna().sum())
    if "episode" in frame:
        stats["episodes"] = int(frame["episode"].nunique())
    return stats
