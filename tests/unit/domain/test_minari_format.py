"""Demonstrations as Minari datasets: the round trip, and what an uploaded archive may not do."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
from persona_client import spaces

from service.domain import demo_format, minari_format
from service.errors import InvalidDemonstration, PayloadTooLarge

minari = pytest.importorskip("minari")

LIMIT = 50 * 1024 * 1024


def _demonstration(rows: int = 60, seed: int = 0) -> demo_format.CanonicalDemonstration:
    rng = np.random.default_rng(seed)
    speed = 12 + np.cumsum(rng.normal(0, 0.05, rows))
    gap = 25 + rng.normal(0, 0.5, rows)
    gap[-10:] = np.nan  # the leader leaves: no leader in the last rows
    leader = speed + 0.3
    leader[-10:] = np.nan
    frame = pd.DataFrame(
        {
            "t": 100.0 + 0.1 * np.arange(rows),
            "speed": speed,
            "gap": gap,
            "leader_speed": leader,
            "x": rng.normal(size=rows),
            "throttle": rng.uniform(size=rows),
        }
    )
    return demo_format.validate(frame, max_rows=10_000)


def _episode(demo: demo_format.CanonicalDemonstration, name: str) -> minari_format.Episode:
    return minari_format.episode(
        demo.frame, driver_name="alice", name=name, demonstration_id=f"dem_{name}"
    )


@pytest.fixture
def written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[Path, list]:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    demos = [_demonstration(seed=0), _demonstration(rows=40, seed=1)]
    directory = minari_format.write_dataset(
        tmp_path, "persona/test-v0", [_episode(d, str(i)) for i, d in enumerate(demos)]
    )
    return directory, demos


def test_an_export_loads_with_minari_in_the_documented_spaces(written: tuple[Path, list]) -> None:
    _, demos = written
    dataset = minari.load_dataset("persona/test-v0")
    assert dataset.observation_space == spaces.observation_space()
    assert dataset.action_space == spaces.action_space()
    assert dataset.total_episodes == 2
    assert dataset.total_steps == sum(d.rows - 1 for d in demos)
    first = next(dataset.iterate_episodes())
    columns = demos[0].columns
    assert first.observations.shape == (60, 5) and first.actions.shape == (59, 1)
    np.testing.assert_array_equal(first.actions[:, 0], columns["accel"][:-1])
    np.testing.assert_array_equal(first.observations[:, 0], columns["speed"])
    # No leader: the gap reads NO_LEADER_GAP and has_leader 0; prev_accel lags the action.
    assert (first.observations[-10:, 1] == spaces.NO_LEADER_GAP).all()
    assert (first.observations[-10:, 3] == 0).all() and (first.observations[:-10, 3] == 1).all()
    np.testing.assert_array_equal(first.observations[1:, 4], columns["accel"][:-1])
    np.testing.assert_array_equal(first.infos["t"], columns["t"])
    assert first.truncations[-1] and not first.terminations.any()


def test_actions_outside_the_environments_box_are_clipped_and_counted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    demo = _demonstration()
    frame = demo.frame.copy()
    frame.loc[5, "accel"], frame.loc[6, "accel"] = -12.0, 4.5  # hard braking, a measured spike
    demo = demo_format.validate(frame, max_rows=10_000)
    meta = {"scenario": "ring_road", "seed": 7, "session_id": "ses_x"}
    episode = minari_format.episode(
        demo.frame, driver_name="bob", name="spiky", demonstration_id="dem_s", meta=meta
    )
    directory = minari_format.write_dataset(tmp_path, "persona/clipped-v0", [episode])
    dataset = minari.load_dataset("persona/clipped-v0")
    recorded = next(dataset.iterate_episodes())
    assert dataset.action_space == spaces.action_space()  # the environment's, -9..3
    assert (recorded.actions[5, 0], recorded.actions[6, 0]) == (-9.0, 3.0)
    assert all(dataset.action_space.contains(a) for a in recorded.actions)
    assert recorded.infos["accel"][5] == -12.0  # the raw value stays in the infos
    # The observation after a clipped step still holds what was recorded (prev_accel).
    assert recorded.observations[6, 4] == -12.0
    assert dataset.storage.metadata["clipped_actions"] == 2
    (episode_meta,) = dataset.storage.get_episode_metadata([0])
    assert episode_meta["clipped_actions"] == 2
    assert (episode_meta["scenario"], episode_meta["seed"]) == ("ring_road", 7)
    # And the round trip to Persona's rows is exact, clipped or not.
    ((_, _, back),) = minari_format.read_zip(
        minari_format.zip_dataset(directory, tmp_path), max_rows=10_000, max_bytes=LIMIT
    )
    assert back.parquet == demo.parquet


def test_exports_with_the_formats_action_bounds_still_import(
    written: tuple[Path, list], tmp_path: Path
) -> None:
    """Datasets exported before the action box was the environment's (±20 m/s²) read."""
    directory, demos = written
    files, meta_name, metadata = _with_metadata(directory, tmp_path)
    old = {"type": "Box", "dtype": "float64", "shape": [1], "low": [-20.0], "high": [20.0]}
    files[meta_name] = json.dumps({**metadata, "action_space": json.dumps(old)}).encode()
    prepared = minari_format.read_zip(_zip(files), max_rows=10_000, max_bytes=LIMIT)
    assert [back.parquet for _, _, back in prepared] == [d.parquet for d in demos]


def test_reading_it_back_gives_the_same_rows(written: tuple[Path, list], tmp_path: Path) -> None:
    directory, demos = written
    prepared = minari_format.read_zip(
        minari_format.zip_dataset(directory, tmp_path), max_rows=10_000, max_bytes=LIMIT
    )
    assert [(driver, name) for driver, name, _ in prepared] == [("alice", "0"), ("alice", "1")]
    for (_, _, back), demo in zip(prepared, demos, strict=True):
        assert list(back.columns) == list(demo.columns)
        for name, values in demo.columns.items():
            np.testing.assert_allclose(back.columns[name], values, atol=1e-6, equal_nan=True)
        assert back.parquet == demo.parquet  # in fact exact: float64 all the way


def _zip(files: dict[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, content in files.items():
            archive.writestr(name, content)
    return buffer.getvalue()


def _files(directory: Path, root: Path) -> dict[str, bytes]:
    return {
        p.relative_to(root).as_posix(): p.read_bytes() for p in directory.rglob("*") if p.is_file()
    }


def _with_metadata(directory: Path, root: Path) -> tuple[dict[str, bytes], str, dict]:
    """The written dataset's files, the name of its metadata file and that metadata."""
    files = _files(directory, root)
    meta_name = "persona/test-v0/data/metadata.json"
    return files, meta_name, json.loads(files[meta_name])


def _refused(data: bytes, *needles: str, error: type = InvalidDemonstration) -> None:
    with pytest.raises(error) as caught:
        minari_format.read_zip(data, max_rows=10_000, max_bytes=LIMIT)
    for needle in needles:
        assert needle in caught.value.message, caught.value.message


def test_what_is_not_a_dataset_is_refused_clearly(
    written: tuple[Path, list], tmp_path: Path
) -> None:
    directory, _ = written
    files, meta_name, metadata = _with_metadata(directory, tmp_path)
    _refused(b"t,speed\n1,2\n", "must be a zip")
    _refused(_zip({"readme.txt": b"hi"}), "not a Minari dataset")
    _refused(_zip({**files, "../evil.txt": b"x"}), "unsafe path")
    _refused(_zip({**files, "/etc/evil": b"x"}), "unsafe path")
    hdf5 = {**files, meta_name: json.dumps({**metadata, "data_format": "hdf5"}).encode()}
    _refused(_zip(hdf5), "'hdf5' is not read")
    other = spaces.observation_space().shape
    box = json.dumps({"type": "Box", "dtype": "float32", "shape": list(other)})
    float32 = json.dumps({**metadata, "observation_space": box}).encode()
    _refused(_zip({**files, meta_name: float32}), "observation_space is not Persona's")
    # Without spaces, minari's own loader would build (import) the env_spec's entry point.
    spec_only = {k: v for k, v in metadata.items() if not k.endswith("_space")}
    spec_only["env_spec"] = json.dumps({"id": "x-v0", "entry_point": "os:system"})
    _refused(_zip({**files, meta_name: json.dumps(spec_only).encode()}), "not Persona's")


def test_a_symbolic_link_member_is_refused(written: tuple[Path, list], tmp_path: Path) -> None:
    directory, _ = written
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, content in _files(directory, tmp_path).items():
            archive.writestr(name, content)
        link = zipfile.ZipInfo("persona/test-v0/data/link")
        link.external_attr = 0o120777 << 16
        archive.writestr(link, "/etc/passwd")
    _refused(buffer.getvalue(), "symbolic link")


def test_sizes_are_bounded_before_decoding(written: tuple[Path, list], tmp_path: Path) -> None:
    directory, _ = written
    data = minari_format.zip_dataset(directory, tmp_path)
    with pytest.raises(PayloadTooLarge, match="unpacks to"):
        minari_format.read_zip(data, max_rows=10_000, max_bytes=1000)
    with pytest.raises(PayloadTooLarge, match="rows"):
        minari_format.read_zip(data, max_rows=70, max_bytes=LIMIT)
    # A zip bomb: a megabyte of zeros that compresses to a kilobyte.
    bomb = io.BytesIO()
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("persona/x/data/metadata.json", b" " * (2 << 20))
    with pytest.raises(PayloadTooLarge):
        minari_format.read_zip(bomb.getvalue(), max_rows=10_000, max_bytes=1 << 20)


def test_compressed_arrow_files_are_refused(written: tuple[Path, list], tmp_path: Path) -> None:
    directory, _ = written
    files = _files(directory, tmp_path)
    part = "persona/test-v0/data/0/part-0.arrow"
    table = pa.ipc.open_file(pa.BufferReader(files[part])).read_all()
    assert not minari_format._ipc_compressed(files[part])
    sink = io.BytesIO()
    options = pa.ipc.IpcWriteOptions(compression="zstd")
    with pa.ipc.new_file(sink, table.schema, options=options) as writer:
        writer.write_table(table)
    assert minari_format._ipc_compressed(sink.getvalue())
    _refused(_zip({**files, part: sink.getvalue()}), "episode 0", "compressed")
    _refused(_zip({**files, part: b"ARROW1 not really"}), "episode 0", "unreadable")


def test_a_relative_root_works_and_a_failed_export_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", "datasets")
    directory = minari_format.write_dataset(
        Path("datasets"), "persona/relative-v0", [_episode(_demonstration(), "0")]
    )
    assert directory == tmp_path / "datasets" / "persona" / "relative-v0"
    assert minari.load_dataset("persona/relative-v0").total_episodes == 1
    broken = minari_format.Episode(
        columns={"t": np.arange(3.0)}, driver_name="x", name="x", demonstration_id="dem_x"
    )
    with pytest.raises(KeyError):
        minari_format.write_dataset(Path("datasets"), "persona/broken-v0", [broken])
    assert not (tmp_path / "datasets" / "persona" / "broken-v0").exists()
