"""Demonstrations as Minari datasets (Farama's format for offline RL), both ways.

A dataset holds one Minari episode per demonstration, in the spaces of the Gymnasium
environments (:mod:`persona_client.spaces`, the one definition). A demonstration of N rows is
N observations (row k's state, with row k - 1's ``accel`` as ``prev_accel``) and N - 1
actions (row k's acceleration, which takes row k to row k + 1): the environment's
``reset(seed)`` observation and the observation after each ``step(action)``, so a session's
demonstration replays in ``persona/<Scenario>-v0`` with its seed. Rewards are 0 (a
demonstration has none: use a controller's learned reward), the last step is truncated.

The action space is the environment's (the default ego's limits, -9..3 m/s²); a recorded
acceleration outside it (a measured trace, a step SUMO's car-following drove) is clipped into
it, and the number of clipped steps is the dataset's and each episode's ``clipped_actions``.
``infos`` carry, for every observation, the row's ``t``, the raw ``accel`` and the format's
optional columns (NaN where a row or a demonstration has none), so a dataset gives back
exactly the rows it was made of. Each episode's metadata names its ``driver_name``, ``name``,
``demonstration_id`` and, for a session's recording, the ``scenario`` and ``seed`` it was
driven in; a dataset of one scenario's sessions names ``persona/<Scenario>-v0`` (``env_spec``).

Writing uses the ``minari`` library (``pip install 'persona-driving[minari]'``) on the arrow
storage. Reading is the upload path and never trusts the archive: it is read in memory
(nothing is unpacked to disk), member names and sizes are checked before anything is
decoded, the spaces must be Persona's (float64 boxes of its shapes: exports whose action box
was the demonstration format's ±20 m/s² read too), and the Arrow files must be uncompressed with
fixed-width columns, so decoding costs at most the bytes sent. ``metadata.json`` is read as
JSON only: the library's own loader would build the environment its ``env_spec`` names,
i.e. import code an uploaded file chooses.
"""

from __future__ import annotations

import io
import json
import posixpath
import re
import shutil
import struct
import tempfile
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from persona_client import spaces

from service.domain import demo_format
from service.errors import InvalidDemonstration, PayloadTooLarge

__all__ = ["DATA_FORMAT", "Episode", "read_zip", "write_dataset", "zip_dataset"]

DATA_FORMAT = "arrow"
INFO_COLUMNS = ("t", "accel", *(c for c in demo_format.OPTIONAL if c != "accel"))
MAX_METADATA_BYTES = 1 << 20
MAX_MEMBERS = 50_000
_EPISODE_FILE = re.compile(r"^(\d{1,9})/([^/]+)$")


@dataclass(frozen=True)
class Episode:
    """One demonstration to write: its columns (the format's, float64) and who drove it."""

    columns: dict[str, np.ndarray]
    driver_name: str
    name: str
    demonstration_id: str
    scenario: str | None = None
    seed: int | None = None


def episode(
    frame: Any,
    *,
    driver_name: str,
    name: str,
    demonstration_id: str,
    meta: dict[str, Any] | None = None,
) -> Episode:
    """An :class:`Episode` from a demonstration's table (its stored Parquet, as pandas) and
    its ``meta`` (a session's names the scenario and seed it was driven in)."""
    meta = meta or {}
    scenario, seed = meta.get("scenario"), meta.get("seed")
    return Episode(
        columns={column: frame[column].to_numpy(dtype=np.float64) for column in frame.columns},
        driver_name=driver_name,
        name=name,
        demonstration_id=demonstration_id,
        scenario=scenario if isinstance(scenario, str) else None,
        seed=int(seed) if isinstance(seed, int) and not isinstance(seed, bool) else None,
    )


# Writing ------------------------------------------------------------------------------------


EGO = spaces.EgoLimits()  # the environments' default ego: their action box


def _actions(accel: np.ndarray) -> tuple[np.ndarray, int]:
    """Steps' accelerations as actions within the environments' action box, and how many
    had to be clipped into it."""
    actions = np.clip(accel[:-1, None], -EGO.max_decel, EGO.max_accel)
    return actions, int(np.count_nonzero(actions[:, 0] != accel[:-1]))


def _buffer(episode: Episode, index: int) -> Any:
    from minari.data_collector.episode_buffer import EpisodeBuffer

    cols = episode.columns
    rows = len(cols["t"])
    accel = np.asarray(cols["accel"], dtype=np.float64)
    prev = np.concatenate(([0.0], accel[:-1]))
    observations = spaces.ego_observations(cols["speed"], cols["gap"], cols["leader_speed"], prev)
    # Lists, not arrays: minari stores a 1-D array per step in a way it cannot read back.
    infos = {
        name: np.asarray(cols[name], dtype=np.float64).tolist() if name in cols else [np.nan] * rows
        for name in INFO_COLUMNS
    }
    truncations = np.zeros(rows - 1, dtype=bool)
    truncations[-1] = True
    return EpisodeBuffer(
        id=index,
        observations=observations,
        actions=_actions(accel)[0],
        rewards=np.zeros(rows - 1),
        terminations=np.zeros(rows - 1, dtype=bool),
        truncations=truncations,
        infos=infos,
    )


def write_dataset(root: Path, dataset_id: str, episodes: Sequence[Episode]) -> Path:
    """Write a Minari dataset ``dataset_id`` under ``root`` (a ``MINARI_DATASETS_PATH``);
    returns its directory. Needs the ``minari`` package."""
    try:
        import minari
        from minari.dataset.minari_storage import MinariStorage
    except ImportError as exc:
        raise InvalidDemonstration(
            "Minari export needs the minari package: pip install 'persona-driving[minari]'",
            status_code=501,
        ) from exc
    from minari.dataset.minari_dataset import parse_dataset_id

    if not episodes:
        raise InvalidDemonstration("a Minari dataset needs at least one demonstration")
    try:
        parse_dataset_id(dataset_id)
    except Exception as exc:
        raise InvalidDemonstration(f"invalid Minari dataset id {dataset_id!r}: {exc}") from exc
    # Absolute: minari resolves an episode's files against a relative path a second time.
    directory = Path(root).resolve() / dataset_id
    if directory.exists():
        raise InvalidDemonstration(f"{directory} already exists; choose another dataset id")
    data_path = directory / "data"
    data_path.mkdir(parents=True)
    try:
        _fill(MinariStorage, data_path, dataset_id, minari.__version__, episodes)
    except BaseException:
        shutil.rmtree(directory, ignore_errors=True)  # no half-written dataset stays behind
        raise
    return directory


def _fill(
    storage_class: Any, data_path: Path, dataset_id: str, version: str, episodes: Sequence[Episode]
) -> None:
    storage = storage_class.new(
        data_path,
        observation_space=spaces.observation_space(),
        action_space=spaces.action_space(EGO),
        env_spec=_environment_spec(episodes),
        data_format=DATA_FORMAT,
        jpeg_encoding=False,
    )
    clipped = [_actions(np.asarray(e.columns["accel"], dtype=np.float64))[1] for e in episodes]
    storage.update_metadata(
        {
            "dataset_id": dataset_id,
            "minari_version": version,
            "author": {"Persona"},
            "algorithm_name": "recorded demonstrations",
            "description": "Car-following demonstrations exported by Persona; observation "
            f"{list(spaces.EGO_OBSERVATION)}, action {list(spaces.ACTION)} [m/s²], "
            f"infos {list(INFO_COLUMNS)} (accel: as recorded, the action clipped into the "
            "action space).",
            "requirements": [],
            "clipped_actions": sum(clipped),
        }
    )
    storage.update_episodes([_buffer(e, i) for i, e in enumerate(episodes)])
    storage.update_episode_metadata(
        [_episode_metadata(e, n) for e, n in zip(episodes, clipped, strict=True)]
    )


def _environment_spec(episodes: Sequence[Episode]) -> Any:
    """The environment's spec if every demonstration was driven in one scenario of ours."""
    from persona_client.gym.registration import registered_spec  # noqa: PLC0415 - gymnasium

    scenarios = {e.scenario for e in episodes}
    return registered_spec(scenarios.pop()) if len(scenarios) == 1 else None


def _episode_metadata(episode: Episode, clipped: int) -> dict[str, Any]:
    meta: dict[str, Any] = {
        "driver_name": episode.driver_name,
        "name": episode.name,
        "demonstration_id": episode.demonstration_id,
        "clipped_actions": clipped,
    }
    if episode.scenario is not None:
        meta["scenario"] = episode.scenario
    if episode.seed is not None:
        meta["seed"] = episode.seed
    return meta


def zip_dataset(directory: Path, root: Path) -> bytes:
    """The dataset directory as a zip, paths relative to ``root`` (unzip into a
    ``MINARI_DATASETS_PATH`` and load it by its id)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for path in sorted(Path(directory).rglob("*")):
            if path.is_file():
                archive.write(path, path.relative_to(root).as_posix())
    return buffer.getvalue()


def dataset_zip(dataset_id: str, episodes: Sequence[Episode]) -> bytes:
    """:func:`write_dataset` into a temporary directory, as :func:`zip_dataset` bytes."""
    with tempfile.TemporaryDirectory(prefix="persona-minari-") as tmp:
        directory = write_dataset(Path(tmp), dataset_id, episodes)
        return zip_dataset(directory, Path(tmp))


# Reading ------------------------------------------------------------------------------------


def _members(data: bytes, max_bytes: int) -> dict[str, bytes]:
    """The archive's files by name, read in memory within ``max_bytes`` (declared and real)."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        infos = archive.infolist()
    except (zipfile.BadZipFile, ValueError, OSError) as exc:
        raise InvalidDemonstration(
            f"a Minari upload must be a zip of the dataset directory: {exc}"
        ) from exc
    if len(infos) > MAX_MEMBERS:
        raise PayloadTooLarge(f"the zip has {len(infos)} members; the limit is {MAX_MEMBERS}")
    declared = sum(max(info.file_size, 0) for info in infos)
    if declared > max_bytes:
        raise PayloadTooLarge(
            f"the zip unpacks to {declared} bytes, more than the limit of {max_bytes}"
        )
    files: dict[str, bytes] = {}
    budget = max_bytes
    for info in infos:
        name = info.filename
        parts = name.split("/")
        if (
            name.startswith("/")
            or "\\" in name
            or "\x00" in name
            or ".." in parts
            or (parts and ":" in parts[0])
        ):
            raise InvalidDemonstration(f"zip member {name!r} has an unsafe path")
        if (info.external_attr >> 16) & 0o170000 == 0o120000:
            raise InvalidDemonstration(f"zip member {name!r} is a symbolic link")
        if info.is_dir():
            continue
        try:
            with archive.open(info) as member:
                content = member.read(budget + 1)  # never more than what is left of the cap
        except (zipfile.BadZipFile, NotImplementedError, RuntimeError, OSError) as exc:
            raise InvalidDemonstration(f"zip member {name!r} cannot be read: {exc}") from exc
        budget -= len(content)
        if budget < 0:
            raise PayloadTooLarge(f"the zip unpacks to more than the limit of {max_bytes} bytes")
        files[posixpath.normpath(name)] = content
    return files


def _dataset_files(files: dict[str, bytes]) -> tuple[dict[str, Any], dict[str, bytes]]:
    """The dataset's metadata and its ``data/`` files (relative names) from the archive."""
    found = [n for n in files if n == "data/metadata.json" or n.endswith("/data/metadata.json")]
    if len(found) != 1:
        raise InvalidDemonstration(
            "not a Minari dataset: the zip must hold exactly one DATASET/data/metadata.json "
            f"(found {len(found)})"
        )
    data_dir = found[0][: -len("metadata.json")]
    metadata = _json(files[found[0]], found[0])
    if not isinstance(metadata, dict):
        raise InvalidDemonstration("not a Minari dataset: metadata.json is not an object")
    fmt = metadata.get("data_format")
    if fmt != DATA_FORMAT:
        raise InvalidDemonstration(
            f"Minari data_format {fmt!r} is not read; only {DATA_FORMAT!r} datasets are "
            "(create yours with data_format='arrow')"
        )
    for key, width in (
        ("observation_space", len(spaces.EGO_OBSERVATION)),
        ("action_space", len(spaces.ACTION)),
    ):
        _check_space(metadata.get(key), width, key)
    inside = {n[len(data_dir) :]: b for n, b in files.items() if n.startswith(data_dir)}
    return metadata, inside


def _json(content: bytes, name: str) -> Any:
    if len(content) > MAX_METADATA_BYTES:
        raise PayloadTooLarge(f"{name} is over {MAX_METADATA_BYTES} bytes")
    try:
        return json.loads(content)
    except ValueError as exc:
        raise InvalidDemonstration(f"{name} is not JSON: {exc}") from exc


def _check_space(serialized: Any, width: int, key: str) -> None:
    """The dataset's space must be Persona's: a float64 Box of shape ``(width,)``. The bounds
    are not compared: the rows are validated as a demonstration's, whatever the box says."""
    try:
        space = json.loads(serialized) if isinstance(serialized, str) else None
    except ValueError:
        space = None
    ok = (
        isinstance(space, dict)
        and space.get("type") == "Box"
        and space.get("dtype") == "float64"
        and space.get("shape") == [width]
    )
    if not ok:
        raise InvalidDemonstration(
            f"the dataset's {key} is not Persona's (a float64 Box of shape "
            f"[{width}]; see the spaces in the documentation): {serialized!r:.200}"
        )


def _ipc_compressed(data: bytes) -> bool:
    """Whether any record batch of an Arrow IPC file uses buffer compression.

    Read from each message's flatbuffer header (Message.header -> RecordBatch.compression)
    before anything is decoded: a compressed buffer declares its own decoded size, so it
    could expand far beyond the bytes sent.
    """
    reader = pa.ipc.MessageReader.open_stream(pa.BufferReader(data[8:]))
    while True:
        try:
            message = reader.read_next_message()
        except StopIteration:
            return False
        if message.type != "record batch":
            continue
        meta = message.metadata.to_pybytes()
        table = struct.unpack_from("<I", meta, 0)[0]
        header = _field(meta, table, 2)
        if header is None:
            continue
        batch = header + struct.unpack_from("<I", meta, header)[0]
        if _field(meta, batch, 3) is not None:
            return True


def _field(buf: bytes, table: int, index: int) -> int | None:
    """Position of field ``index`` of the flatbuffer table at ``table``; None if absent."""
    vtable = table - struct.unpack_from("<i", buf, table)[0]
    size = struct.unpack_from("<H", buf, vtable)[0]
    slot = 4 + 2 * index
    if slot + 2 > size:
        return None
    offset = struct.unpack_from("<H", buf, vtable + slot)[0]
    return table + offset if offset else None


_FIXED = (pa.types.is_floating, pa.types.is_integer, pa.types.is_boolean)


def _check_schema(schema: pa.Schema, where: str) -> None:
    expected = {
        "observations": len(spaces.EGO_OBSERVATION),
        "actions": len(spaces.ACTION),
    }
    for name, width in expected.items():
        if name not in schema.names:
            raise InvalidDemonstration(f"{where}: column {name!r} is missing")
        kind = schema.field(name).type
        if not (pa.types.is_fixed_size_list(kind) and kind.list_size == width):
            raise InvalidDemonstration(f"{where}: {name!r} has type {kind}, not the Box's")
    for field in schema:
        kind = field.type
        leaves = [f.type for f in kind] if pa.types.is_struct(kind) else [kind]
        leaves = [k.value_type if pa.types.is_fixed_size_list(k) else k for k in leaves]
        if not all(any(test(k) for test in _FIXED) for k in leaves):
            raise InvalidDemonstration(f"{where}: column {field.name!r} has type {kind}")


def _read_episode(parts: list[bytes], where: str) -> pa.Table:
    tables = []
    for part in parts:
        if not part.startswith(b"ARROW1"):
            raise InvalidDemonstration(f"{where}: not an Arrow IPC file")
        try:
            if _ipc_compressed(part):
                raise InvalidDemonstration(f"{where}: compressed Arrow files are not read")
            reader = pa.ipc.open_file(pa.BufferReader(part))
            _check_schema(reader.schema, where)
            tables.append(reader.read_all())
        except InvalidDemonstration:
            raise
        except Exception as exc:  # pyarrow and struct raise several types for a bad file
            raise InvalidDemonstration(f"{where}: unreadable Arrow file: {exc}") from exc
    try:
        return pa.concat_tables(tables)
    except pa.ArrowInvalid as exc:
        raise InvalidDemonstration(f"{where}: its files disagree: {exc}") from exc


def _matrix(column: pa.ChunkedArray, width: int) -> np.ndarray:
    values = column.combine_chunks().flatten().to_numpy(zero_copy_only=False)
    return np.asarray(values, dtype=np.float64).reshape(-1, width)


def _columns(table: pa.Table) -> dict[str, np.ndarray]:
    """An episode's table as the demonstration format's columns."""
    observations = _matrix(table.column("observations"), len(spaces.EGO_OBSERVATION))
    state = spaces.split_observations(observations)
    infos: dict[str, np.ndarray] = {}
    if "infos" in table.column_names:
        struct_column = table.column("infos").combine_chunks()
        for i, field in enumerate(struct_column.type):
            values = struct_column.field(i)
            if pa.types.is_fixed_size_list(field.type):  # how Minari stores an array per step
                if field.type.list_size != 1:
                    continue
                values = values.flatten()
            if field.name in INFO_COLUMNS:
                infos[field.name] = np.asarray(
                    values.to_numpy(zero_copy_only=False), dtype=np.float64
                )
    if "t" not in infos:
        raise InvalidDemonstration("the episode's infos have no 't' (time of each observation)")
    columns = {"t": infos["t"], **{k: state[k] for k in ("speed", "gap", "leader_speed")}}
    actions = _matrix(table.column("actions"), 1)[:, 0]
    # Without a recorded accel, row k's is action k; the last row repeats the one before.
    columns["accel"] = infos.get("accel", np.concatenate((actions[:-1], actions[-2:-1])))
    for name in INFO_COLUMNS[2:]:
        if name in infos and not np.isnan(infos[name]).all():
            columns[name] = infos[name]
    return columns


def _name(value: Any, fallback: str) -> str:
    if isinstance(value, str) and value.strip() and len(value) <= demo_format.MAX_KEY_LENGTH:
        return value
    return fallback


def read_zip(
    data: bytes, *, max_rows: int, max_bytes: int
) -> list[tuple[str, str, demo_format.CanonicalDemonstration]]:
    """A zipped Minari dataset as ``(driver name, episode name, demonstration)``, validated.

    The driver is the episode's ``driver_name`` (Persona's own export), else the dataset id.
    """
    files = _members(data, max_bytes)
    metadata, inside = _dataset_files(files)
    dataset_name = _name(metadata.get("dataset_id"), "minari dataset")
    episodes: dict[int, list[str]] = {}
    for name in sorted(inside):
        match = _EPISODE_FILE.match(name)
        if match and match.group(2).endswith(".arrow"):
            episodes.setdefault(int(match.group(1)), []).append(name)
    if not episodes:
        raise InvalidDemonstration("the Minari dataset has no episodes")
    prepared = []
    total = 0
    for episode_id in sorted(episodes):
        where = f"episode {episode_id}"
        meta_file = inside.get(f"{episode_id}/metadata.json")
        meta = _json(meta_file, f"{where}/metadata.json") if meta_file else {}
        meta = meta if isinstance(meta, dict) else {}
        table = _read_episode([inside[n] for n in episodes[episode_id]], where)
        total += table.num_rows
        if total > max_rows:
            raise PayloadTooLarge(f"the dataset has more than the limit of {max_rows} rows")
        try:
            columns = _columns(table)
            canonical = demo_format.validate_columns(
                columns, rows=table.num_rows, max_rows=max_rows
            )
        except InvalidDemonstration as exc:
            raise InvalidDemonstration(f"{where}: {exc.message}") from exc
        driver = _name(meta.get("driver_name"), dataset_name)
        prepared.append((driver, _name(meta.get("name"), f"episode {episode_id}"), canonical))
    return prepared
