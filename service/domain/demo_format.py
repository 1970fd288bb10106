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
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

# The column names live in demo_columns and the parsers in demo_reader (both shared with
# this module); they are re-exported here, so the format has one entry point.
from service.domain.demo_columns import (
    CANONICAL_ORDER,
    KNOWN_COLUMNS,
    MAX_KEY_LENGTH,
    MULTI_DRIVER_KEYS,
    OPTIONAL,
    REQUIRED,
)
from service.domain.demo_reader import guess_format, read_table
from service.errors import InvalidDemonstration, PayloadTooLarge

__all__ = [
    "CANONICAL_ORDER",
    "KNOWN_COLUMNS",
    "MAX_KEY_LENGTH",
    "MULTI_DRIVER_KEYS",
    "OPTIONAL",
    "REQUIRED",
    "CanonicalDemonstration",
    "InvalidDemonstration",
    "PayloadTooLarge",
    "from_parquet",
    "guess_format",
    "read_table",
    "split_multi_driver",
    "summarize",
    "to_parquet",
    "validate",
    "validate_columns",
]

NEGATIVE_SPEED_TOLERANCE = 1.0  # m/s
MAX_SPEED = 60.0  # m/s
MAX_ABS_ACCEL = 20.0  # m/s²
MAX_GAP = 10_000.0  # m: a leader 10 km away is no leader
# Every other value (t, x, y, pos, requested_accel, ...): far beyond anything physical,
# small enough that statistics over it cannot overflow to inf.
MAX_ABS_VALUE = 1e9
MIN_DT, MAX_DT = 0.01, 1.0
DT_TOLERANCE = 0.05
MIN_ROWS = 10


@dataclass(frozen=True)
class CanonicalDemonstration:
    """A validated demonstration: its columns (canonical order), canonical Parquet bytes
    and summary."""

    columns: dict[str, np.ndarray]
    parquet: bytes
    dt: float
    stats: dict[str, Any]

    @property
    def frame(self) -> pd.DataFrame:
        # Built on demand: an import holds thousands of these and never needs the table.
        return pd.DataFrame(self.columns)

    @property
    def rows(self) -> int:
        return len(self.columns["t"])

    @property
    def duration_s(self) -> float:
        t = self.columns["t"]
        return float(t[-1] - t[0])


def split_multi_driver(frame: pd.DataFrame) -> Iterator[tuple[str, str, dict[str, np.ndarray]]]:
    """Yield ``(driver_id, episode_id, columns)`` for a multi-driver car-following file, in
    order of first appearance; ``columns`` are float64 arrays for :func:`validate_columns`.

    The table is converted to numbers once and cut by one stable sort, so the work is
    O(rows log rows) and per episode only numpy indexing remains.
    """
    missing = [c for c in MULTI_DRIVER_KEYS if c not in frame.columns]
    if missing:
        raise InvalidDemonstration(
            f"column {missing[0]!r} is missing: a multi-driver file needs driver_id and episode_id"
        )
    frame = frame.reset_index(drop=True)
    drivers, episodes = (_key_column(frame[name], name) for name in MULTI_DRIVER_KEYS)
    codes, _ = pd.MultiIndex.from_arrays([drivers, episodes]).factorize()
    order = np.argsort(codes, kind="stable")
    starts = np.concatenate(([0], np.cumsum(np.bincount(codes))))
    try:
        columns = {name: _numeric(frame[name], name) for name in CANONICAL_ORDER if name in frame}
    except _CellError as exc:
        group = int(codes[exc.row])
        index = order[starts[group] : starts[group + 1]]
        raise InvalidDemonstration(
            f"driver {drivers[exc.row]!r}, episode {episodes[exc.row]!r}: column "
            f"{exc.column!r}, row {int(np.searchsorted(index, exc.row))}: {exc.why} "
            "(rows count within the episode)"
        ) from None
    for group in range(len(starts) - 1):
        index = order[starts[group] : starts[group + 1]]
        first = int(index[0])
        yield drivers[first], episodes[first], {name: v[index] for name, v in columns.items()}


def _key_column(values: pd.Series, name: str) -> list[str]:
    """A driver_id or episode_id as names: present, a string or an integer, at most
    MAX_KEY_LENGTH characters (a driver_id becomes a driver's name)."""
    # One pass in Python over the cells: JSON hands over arbitrary objects (lists, bools,
    # 400-digit integers) that no vectorised check sees through.
    names: list[str] = []
    for row, value in enumerate(values.tolist()):
        if isinstance(value, str):
            text = value
        elif isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
            text = str(value) if abs(value) < 10**MAX_KEY_LENGTH else "x" * (MAX_KEY_LENGTH + 1)
        elif isinstance(value, (float, np.floating)) and np.isfinite(value):
            text = str(value)
        elif value is None or (isinstance(value, (float, np.floating)) and np.isnan(value)):
            raise _refuse(name, row, "is empty; every row needs a driver_id and an episode_id")
        else:
            raise _refuse(name, row, f"must be a string or an integer, not {type(value).__name__}")
        if not text.strip():
            raise _refuse(name, row, "is empty; every row needs a driver_id and an episode_id")
        if len(text) > MAX_KEY_LENGTH:
            raise _refuse(
                name, row, f"is {len(text)} characters long; at most {MAX_KEY_LENGTH} are allowed"
            )
        names.append(text)
    return names


def _first_bad(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


class _CellError(InvalidDemonstration):
    """A refused cell; keeps where it is, so an import can name the episode it belongs to."""

    def __init__(self, column: str, row: int, why: str) -> None:
        super().__init__(f"column {column!r}, row {row}: {why}")
        self.column, self.row, self.why = column, row, why


def _refuse(column: str, row: int, why: str) -> InvalidDemonstration:
    return _CellError(column, row, why)


def _numeric(values: pd.Series, name: str) -> np.ndarray:
    """A column as float64, refusing what is not a number (text, true/false, huge integers)."""
    if pd.api.types.is_bool_dtype(values.dtype):
        raise _refuse(name, 0, "is true/false, not a number")
    if pd.api.types.is_numeric_dtype(values.dtype):
        return values.to_numpy(dtype=np.float64, na_value=np.nan)
    # Mixed cells (JSON, or CSV text among numbers): one pass in Python, O(rows).
    out = np.empty(len(values), dtype=np.float64)
    for row, value in enumerate(values.tolist()):
        if value is None:
            out[row] = np.nan
        elif isinstance(value, (bool, np.bool_)):
            raise _refuse(name, row, "is true/false, not a number")
        elif isinstance(value, (int, np.integer)):
            # A 400-digit integer does not fit a float; a bound far beyond any physical
            # value refuses it with the column's name instead of an OverflowError.
            if abs(int(value)) > MAX_ABS_VALUE:
                raise _refuse(name, row, f"value is beyond the bound of {MAX_ABS_VALUE:g}")
            out[row] = float(value)
        elif isinstance(value, (float, np.floating)):
            out[row] = float(value)
        elif isinstance(value, str):
            try:
                out[row] = float(value) if value.strip() else np.nan
            except ValueError:
                raise _refuse(name, row, "is not a number") from None
        else:
            raise _refuse(name, row, "is not a number")
    return out


def validate(frame: pd.DataFrame, *, max_rows: int) -> CanonicalDemonstration:
    """Check a table against the format; return its canonical form or raise."""
    if len(frame) > max_rows:
        raise PayloadTooLarge(f"{len(frame)} rows is more than the limit of {max_rows}")
    frame = frame.reset_index(drop=True)
    columns = {name: _numeric(frame[name], name) for name in CANONICAL_ORDER if name in frame}
    return validate_columns(columns, rows=len(frame), max_rows=max_rows)


def validate_columns(
    columns: dict[str, np.ndarray], *, rows: int, max_rows: int
) -> CanonicalDemonstration:
    """:func:`validate` on float64 columns of ``rows`` rows (the format's columns only).

    Every check is a vectorised pass or one sort, so the work is O(rows log rows) whatever
    the number of episodes, and no pandas call runs per column: an import validates
    thousands of small episodes, where pandas' fixed cost per call dominated.
    """
    if rows > max_rows:
        raise PayloadTooLarge(f"{rows} rows is more than the limit of {max_rows}")
    missing = [c for c in REQUIRED if c not in columns]
    if missing:
        raise InvalidDemonstration(
            f"column {missing[0]!r} is missing; required columns are {', '.join(REQUIRED)}"
        )
    if rows < MIN_ROWS:
        raise InvalidDemonstration(f"{rows} rows is too short; at least {MIN_ROWS} needed")
    columns = dict(columns)
    _check_cells(columns)
    dt, order, same = _time_steps(columns, rows)
    _check_ranges(columns)
    if "accel" not in columns:
        columns["accel"] = _derive_accel(columns["speed"], columns["t"], order, same)
    _check_accel_and_pedals(columns)

    ordered = {name: columns[name] for name in CANONICAL_ORDER if name in columns}
    return CanonicalDemonstration(
        columns=ordered, parquet=_to_parquet(ordered), dt=dt, stats=_summarize(ordered, dt)
    )


def _check_cells(columns: dict[str, np.ndarray]) -> None:
    """Every cell finite (or empty where the format allows it) and within the bounds."""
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
        # Finite is not enough: 1e200 squares to inf in the statistics.
        beyond = np.abs(np.nan_to_num(values, nan=0.0)) > MAX_ABS_VALUE
        if beyond.any():
            row = _first_bad(beyond)
            raise _refuse(
                name, row, f"value {values[row]:g} is beyond the bound of {MAX_ABS_VALUE:g}"
            )
    if (np.isnan(columns["leader_speed"]) & ~no_leader).any():
        row = _first_bad(np.isnan(columns["leader_speed"]) & ~no_leader)
        raise _refuse("leader_speed", row, "is empty although there is a gap to a leader")


def _time_steps(columns: dict[str, np.ndarray], rows: int) -> tuple[float, np.ndarray, np.ndarray]:
    """The time step of every episode, checked: ``(dt, order, same)``, where ``order`` sorts
    the rows by episode (stable) and ``same[i]`` says whether sorted rows i and i+1 belong
    to one episode."""
    episodes = columns.get("episode", np.zeros(rows))
    t = columns["t"]
    # Rows of one episode need not be contiguous: a stable sort by episode puts each
    # episode's rows together in file order, and consecutive pairs of the same episode are
    # its time steps. (One np.flatnonzero per episode made this O(rows x episodes).)
    order = np.argsort(episodes, kind="stable")
    same = episodes[order][1:] == episodes[order][:-1]
    later = order[1:][same]  # the later row of each step
    earlier = order[:-1][same]
    steps = t[later] - t[earlier]
    if (steps <= 0).any():
        row = int(later[steps <= 0].min())
        raise _refuse("t", row, "time does not increase (it must be strictly increasing)")
    if not len(steps):
        raise _refuse("t", 1, "no episode has two rows, so there is no time step")
    # Rounded: a median of float differences carries noise in the last digits (0.1000000000000014).
    dt = round(float(np.median(steps)), 9)
    if not MIN_DT <= dt <= MAX_DT:
        raise _refuse("t", 1, f"time step {dt:g} s is outside [{MIN_DT}, {MAX_DT}] s")
    irregular = np.abs(steps - dt) > DT_TOLERANCE * dt
    if irregular.any():
        row = int(later[irregular].min())
        raise _refuse("t", row, f"irregular time step (expected every {dt:g} s)")
    return dt, order, same


def _check_ranges(columns: dict[str, np.ndarray]) -> None:
    """Speeds in m/s within measurement noise of zero and below MAX_SPEED; gaps in range."""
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
    if (np.nan_to_num(gap, nan=0.0) > MAX_GAP).any():
        row = _first_bad(np.nan_to_num(gap, nan=0.0) > MAX_GAP)
        raise _refuse("gap", row, f"gap {gap[row]:g} m is beyond the bound of {MAX_GAP:g} m")


def _check_accel_and_pedals(columns: dict[str, np.ndarray]) -> None:
    accel = columns["accel"]
    if (np.abs(accel) > MAX_ABS_ACCEL).any():
        row = _first_bad(np.abs(accel) > MAX_ABS_ACCEL)
        raise _refuse("accel", row, f"acceleration {accel[row]:g} m/s² is impossible")
    for name in ("throttle", "brake"):
        if name in columns:
            values = np.nan_to_num(columns[name], nan=0.0)
            if ((values < 0) | (values > 1)).any():
                raise _refuse(name, _first_bad((values < 0) | (values > 1)), "must lie in [0, 1]")


def _derive_accel(
    speed: np.ndarray, t: np.ndarray, order: np.ndarray, same: np.ndarray
) -> np.ndarray:
    """Forward difference a[k] = (v[k+1] - v[k]) / dt, so v[k+1] = v[k] + a[k]·dt holds.

    ``order`` sorts the rows by episode (stable) and ``same[i]`` says whether sorted rows
    i and i+1 belong to one episode; an episode's last row repeats the one before it.
    """
    accel = np.zeros_like(speed)
    later, earlier = order[1:][same], order[:-1][same]
    accel[earlier] = (speed[later] - speed[earlier]) / (t[later] - t[earlier])
    # Sorted row i+1 is an episode's last row with a predecessor when pair i is a step and
    # pair i+1 is not (or i+1 is the very last row).
    ends = same & ~np.append(same[1:], False)
    accel[order[1:][ends]] = accel[order[:-1][ends]]
    return accel


def to_parquet(frame: pd.DataFrame) -> bytes:
    """Canonical bytes: fixed column order, float64, no pandas metadata, zstd.

    The same table always gives the same bytes, so the sha256 of the bytes names
    the demonstration's content.
    """
    return _to_parquet({c: frame[c].to_numpy(dtype=np.float64) for c in frame.columns})


def _to_parquet(columns: dict[str, np.ndarray]) -> bytes:
    table = pa.Table.from_arrays(
        [pa.array(np.asarray(v, dtype=np.float64), type=pa.float64()) for v in columns.values()],
        names=list(columns),
    )
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="zstd", write_statistics=False, store_schema=False)
    return sink.getvalue()


def from_parquet(data: bytes) -> pd.DataFrame:
    return pq.read_table(io.BytesIO(data)).to_pandas()


def summarize(frame: pd.DataFrame, dt: float) -> dict[str, Any]:
    return _summarize({name: frame[name].to_numpy(dtype=np.float64) for name in frame}, dt)


def _summarize(columns: dict[str, np.ndarray], dt: float) -> dict[str, Any]:
    def describe(values: np.ndarray) -> dict[str, float | None]:
        finite = values[~np.isnan(values)]
        if not len(finite):
            return {"mean": None, "std": None, "min": None, "max": None}
        return {
            "mean": round(float(finite.mean()), 6),
            "std": round(float(finite.std(ddof=0)), 6),
            "min": round(float(finite.min()), 6),
            "max": round(float(finite.max()), 6),
        }

    t = columns["t"]
    stats: dict[str, Any] = {
        name: describe(columns[name])
        for name in ("speed", "gap", "leader_speed", "accel")
        if name in columns
    }
    stats["rows"] = len(t)
    stats["dt"] = dt
    stats["duration_s"] = float(t[-1] - t[0])
    stats["negative_speed_rows"] = int((columns["speed"] < 0).sum())
    stats["no_leader_rows"] = int(np.isnan(columns["gap"]).sum())
    if "episode" in columns:
        stats["episodes"] = len(np.unique(columns["episode"]))
    return stats
