"""Reading an uploaded demonstration (CSV, Parquet, JSON records) into a table, bounded.

An upload can be a few kB that expands to gigabytes, so each parser checks what it will
build (rows from the line count, the JSON record count or the Parquet footer) before it
builds it, and decodes only the format's columns. Validation is
:mod:`service.domain.demo_format`'s.
"""

from __future__ import annotations

import io
import json

import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from service.domain.demo_columns import KNOWN_COLUMNS, MAX_KEY_LENGTH, MULTI_DRIVER_KEYS
from service.errors import InvalidDemonstration, PayloadTooLarge


def read_table(
    data: bytes,
    fmt: str,
    *,
    max_rows: int | None = None,
    max_json_bytes: int | None = None,
) -> pd.DataFrame:
    """Parse an upload. ``fmt`` is ``csv``, ``parquet`` or ``json`` (records).

    Only the format's columns (:data:`KNOWN_COLUMNS`) are decoded: an upload can be a
    few kB that expands to gigabytes, so each parser is bounded before it builds
    anything (rows from the line count, the JSON record count or the Parquet footer),
    and columns nobody reads are never decoded.
    """
    if fmt not in ("csv", "parquet", "json"):
        raise InvalidDemonstration(f"unknown format {fmt!r}; use csv, parquet or json")
    if fmt == "parquet":
        return _read_parquet(data, max_rows)
    try:
        if fmt == "csv":
            if max_rows is not None and data.count(b"\n") > max_rows + 1:
                raise PayloadTooLarge(f"the file has more than the limit of {max_rows} rows")
            return pd.read_csv(
                io.BytesIO(data),
                usecols=lambda name: name in KNOWN_COLUMNS,
                # Ids are names: "007" stays "007".
                dtype={key: str for key in MULTI_DRIVER_KEYS},
            )
        return _read_json(data, max_rows, max_json_bytes)
    except (InvalidDemonstration, PayloadTooLarge):
        raise
    except Exception as exc:  # the parsers raise many types; all mean "unreadable"
        raise InvalidDemonstration(f"could not read the file as {fmt}: {exc}") from exc


def _read_json(data: bytes, max_rows: int | None, max_json_bytes: int | None) -> pd.DataFrame:
    # Parsed JSON costs about 10-20 times its size in Python objects, so JSON has its own,
    # smaller byte cap; every record is an object, so counting "{" bounds the rows unparsed.
    if max_json_bytes is not None and len(data) > max_json_bytes:
        raise PayloadTooLarge(
            f"a JSON upload of {len(data)} bytes is over the limit of {max_json_bytes} bytes; "
            "send larger files as CSV or Parquet"
        )
    if max_rows is not None and data.count(b"{") > max_rows + 1:
        raise PayloadTooLarge(f"the file has more than the limit of {max_rows} rows")
    records = json.loads(data)
    if isinstance(records, dict) and "records" in records:
        records = records["records"]
    if not isinstance(records, list):
        raise InvalidDemonstration("JSON upload must be a list of records (one per row)")
    present: set[str] = set()
    for row, record in enumerate(records):
        if not isinstance(record, dict):
            raise InvalidDemonstration(f"JSON record {row} is not an object")
        present.update(key for key in record if key in KNOWN_COLUMNS)
    # Column by column and only the known keys: a record with a million other keys must
    # not become a million-column table.
    columns = {
        key: pd.Series([record.get(key) for record in records], dtype=object)
        for key in KNOWN_COLUMNS
        if key in present
    }
    return pd.DataFrame(columns, index=pd.RangeIndex(len(records)))


def _read_parquet(data: bytes, max_rows: int | None) -> pd.DataFrame:
    """Check the footer (rows, columns, types, declared sizes) before decoding any data."""
    try:
        parquet = pq.ParquetFile(io.BytesIO(data))
        meta = parquet.metadata
        schema = parquet.schema_arrow
    except Exception as exc:  # pyarrow raises several types for a bad footer
        raise InvalidDemonstration(f"could not read the file as parquet: {exc}") from exc
    # The row groups are what the reader decodes; the file-level count could disagree.
    rows = max(meta.num_rows, sum(meta.row_group(i).num_rows for i in range(meta.num_row_groups)))
    if max_rows is not None and rows > max_rows:
        raise PayloadTooLarge(f"{rows} rows is more than the limit of {max_rows}")
    selected: list[str] = []
    strings: list[str] = []
    for field in schema:
        if field.name not in KNOWN_COLUMNS or field.name in selected:
            continue
        kind = field.type
        numeric = pa.types.is_integer(kind) or pa.types.is_floating(kind) or pa.types.is_null(kind)
        text = pa.types.is_string(kind) or pa.types.is_large_string(kind)
        if numeric or (text and field.name in MULTI_DRIVER_KEYS):
            selected.append(field.name)
            if text:
                strings.append(field.name)
            continue
        wanted = "a string or an integer" if field.name in MULTI_DRIVER_KEYS else "a number"
        raise InvalidDemonstration(
            f"column {field.name!r} has Parquet type {kind}; it must be {wanted}"
        )
    # What the footer says the selected columns decode to; a cell is at most 8 bytes, or a
    # name of MAX_KEY_LENGTH characters, plus page overhead.
    declared = 0
    for i in range(meta.num_row_groups):
        group = meta.row_group(i)
        for j in range(group.num_columns):
            chunk = group.column(j)
            if chunk.path_in_schema in selected:
                declared += max(chunk.total_uncompressed_size, 0)
    per_row = sum(4 * MAX_KEY_LENGTH + 8 if name in strings else 8 for name in selected)
    allowed = rows * per_row + (1 << 20) * (1 + meta.num_row_groups)
    if declared > allowed:
        raise PayloadTooLarge(
            f"the Parquet file declares {declared} bytes of data for {rows} rows, "
            f"more than the {allowed} bytes such rows can take"
        )
    try:
        # Names stay dictionary-encoded: a repeated long name is checked once, not copied
        # into every row.
        table = pq.read_table(io.BytesIO(data), columns=selected, read_dictionary=strings)
        frame = {}
        for name in selected:
            column = table.column(name)
            if name in strings:
                for chunk in column.chunks:
                    longest = pc.max(pc.utf8_length(chunk.dictionary)).as_py() or 0
                    if longest > MAX_KEY_LENGTH:
                        raise InvalidDemonstration(
                            f"column {name!r}: a value of {longest} characters is longer "
                            f"than the limit of {MAX_KEY_LENGTH}"
                        )
                frame[name] = pd.Series(column.to_pandas(), dtype=object)
            else:
                frame[name] = column.to_pandas()
        return pd.DataFrame(frame, index=pd.RangeIndex(table.num_rows))
    except InvalidDemonstration:
        raise
    except Exception as exc:  # corrupt pages surface only while decoding
        raise InvalidDemonstration(f"could not read the file as parquet: {exc}") from exc


def guess_format(filename: str | None, content_type: str | None) -> str:
    name = (filename or "").lower()
    ctype = (content_type or "").lower()
    if name.endswith(".parquet") or "parquet" in ctype:
        return "parquet"
    if name.endswith(".json") or "json" in ctype:
        return "json"
    return "csv"
