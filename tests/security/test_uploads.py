"""Findings 2 and 4 of the hardening review, and the upload parts of 5 and 6.

2. A 545 kB Parquet file of 30 M rows raised the server's memory by 2 GB before the row cap
   refused it, and it was parsed before ownership was checked.
4. Validation was O(rows x episodes) (a 200k-row CSV in 2-row episodes: 50 s of CPU) and an
   import of 10,000 episodes held SQLite's write lock for 18 s, stalling other accounts.
5. A 400-digit integer in a JSON upload answered 500.
6. ``speed: true``, ``gap: 1e200`` and 5,000-character imported ids were accepted.

Each test reproduces the attack as reported; the fixes make them 4xx that change nothing.
"""

from __future__ import annotations

import io
import json
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from service.domain import demo_format, demonstrations
from tests.conftest import ADMIN_KEY, RunningService, idm_follower

PARQUET = {"Content-Type": "application/vnd.apache.parquet"}
CSV = {"Content-Type": "text/csv"}


def parquet_bomb(rows: int = 30_000_000) -> bytes:
    """Constant columns, dictionary-encoded and compressed: a few hundred kB, ``rows`` rows."""
    chunk = 1_000_000
    block = pa.table({name: pa.array(np.zeros(chunk)) for name in demo_format.REQUIRED})
    sink = io.BytesIO()
    with pq.ParquetWriter(sink, block.schema, compression="zstd") as writer:
        for _ in range(rows // chunk):
            writer.write_table(block, row_group_size=chunk)
    return sink.getvalue()


def rss_peak_mb(pid: int) -> float:
    """The process's peak resident memory (VmHWM), so a freed spike still counts."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmHWM")


def account(service: RunningService, name: str) -> httpx.Client:
    admin = httpx.Client(
        base_url=service.url, headers={"Authorization": f"Bearer {ADMIN_KEY}"}, timeout=120
    )
    response = admin.post("/v1/accounts", json={"name": name})
    assert response.status_code == 201, response.text
    key = response.json()["api_key"]
    admin.close()
    return httpx.Client(
        base_url=service.url, headers={"Authorization": f"Bearer {key}"}, timeout=120
    )


def blob_files(data_dir: Path) -> set[str]:
    return {p.name for p in (data_dir / "blobs").rglob("*") if p.is_file()}


# Finding 2: the Parquet bomb, through the real service.


@pytest.mark.slow
def test_parquet_bomb_is_refused_from_its_footer_without_memory(service: RunningService) -> None:
    bomb = parquet_bomb()
    assert len(bomb) < 2_000_000  # the report's file was 545 kB
    alice, bob = account(service, "alice"), account(service, "bob")
    driver = alice.post("/v1/drivers", json={"name": "a"}).json()["id"]
    before = rss_peak_mb(service.process.pid)

    # Another account's driver: 404 before the body is even parsed.
    response = bob.post(f"/v1/drivers/{driver}/demonstrations", content=bomb, headers=PARQUET)
    assert response.status_code == 404, response.text
    # The owner: 413 from the footer's row count (2 M rows is the service's cap).
    response = alice.post(f"/v1/drivers/{driver}/demonstrations", content=bomb, headers=PARQUET)
    assert response.status_code == 413, response.text
    body = response.json()
    assert body["error"] == "payload_too_large" and "30000000 rows" in body["detail"]

    growth = rss_peak_mb(service.process.pid) - before
    assert growth < 200, f"peak memory grew by {growth:.0f} MB"  # decoding it took 2 GB
    assert alice.get("/v1/demonstrations").json()["count"] == 0
    assert blob_files(service.data_dir) == set()


def test_parquet_footer_is_checked_before_any_data_is_decoded(monkeypatch) -> None:
    def no_decoding(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("the data was decoded")

    monkeypatch.setattr(pq, "read_table", no_decoding)
    with pytest.raises(demo_format.PayloadTooLarge, match="30000000 rows"):
        demo_format.read_table(parquet_bomb(), "parquet", max_rows=2_000_000)
    typed = pa.table({"t": pa.array([0.0] * 20), "speed": pa.array([True] * 20)})
    sink = io.BytesIO()
    pq.write_table(typed, sink)
    with pytest.raises(demo_format.InvalidDemonstration, match="'speed' has Parquet type bool"):
        demo_format.read_table(sink.getvalue(), "parquet", max_rows=2_000_000)


def test_parquet_columns_outside_the_format_are_not_decoded() -> None:
    frame = idm_follower(50)
    table = pa.Table.from_pandas(frame, preserve_index=False).append_column(
        "junk", pa.array(["x" * 10_000] * 50)
    )
    sink = io.BytesIO()
    pq.write_table(table, sink)
    read = demo_format.read_table(sink.getvalue(), "parquet", max_rows=1000)
    assert "junk" not in read.columns and len(read) == 50


def test_long_names_in_parquet_imports_are_refused_from_the_dictionary() -> None:
    frame = idm_follower(20).assign(driver_id="d" * 5000, episode_id="e")
    sink = io.BytesIO()
    pq.write_table(pa.Table.from_pandas(frame, preserve_index=False), sink)
    with pytest.raises(demo_format.InvalidDemonstration, match="5000 characters"):
        demo_format.read_table(sink.getvalue(), "parquet", max_rows=1000)


def test_csv_and_json_row_counts_are_bounded_before_parsing(app_client) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(demo_format.PayloadTooLarge, match="rows"):
        demo_format.read_table(
            b"t,speed,gap,leader_speed\n" + b"0,0,0,0\n" * 101, "csv", max_rows=100
        )
    with pytest.raises(demo_format.PayloadTooLarge, match="rows"):
        demo_format.read_table(b"[" + b"{}," * 101 + b"{}]", "json", max_rows=100)
    with pytest.raises(demo_format.PayloadTooLarge, match="JSON upload"):
        demo_format.read_table(b"[" + b" " * 5000 + b"]", "json", max_json_bytes=4096)


# Finding 4: validation in O(rows), imports in short transactions.


def _two_row_episodes(rows: int) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "t": np.arange(rows) * 0.1,
            "speed": 10.0,
            "gap": 20.0,
            "leader_speed": 10.0,
            "episode": np.arange(rows) // 2,
        }
    )


def _cpu_seconds(frame: pd.DataFrame) -> float:
    best = float("inf")
    for _ in range(3):  # best of three: the least disturbed by other processes
        start = time.process_time()
        demo_format.validate(frame, max_rows=10**7)
        best = min(best, time.process_time() - start)
    return best


def test_validation_work_grows_linearly_with_rows() -> None:
    # 200k rows in 2-row episodes took 50 s of CPU, about x9 per doubling.
    small, large = (
        _cpu_seconds(_two_row_episodes(100_000)),
        _cpu_seconds(_two_row_episodes(200_000)),
    )
    assert large <= 2.5 * small + 0.02, f"{small:.3f} s -> {large:.3f} s for twice the rows"


def _multi_driver_csv(episodes: int, rows: int = 10, drivers: int = 50) -> bytes:
    frame = pd.DataFrame(
        {
            "driver_id": np.repeat([f"d{i % drivers}" for i in range(episodes)], rows),
            "episode_id": np.repeat([f"e{i}" for i in range(episodes)], rows),
            "t": np.tile(np.arange(rows) * 0.1, episodes),
            "speed": np.tile(10.0 + np.arange(rows) * 0.01, episodes),
            "gap": 20.0,
            "leader_speed": 10.0,
        }
    )
    return frame.to_csv(index=False).encode()


@pytest.mark.slow
def test_another_accounts_write_succeeds_during_a_10000_episode_import(
    service: RunningService,
) -> None:
    alice, bob = account(service, "alice"), account(service, "bob")
    body = _multi_driver_csv(10_000)
    result: dict[str, Any] = {}

    def run_import() -> None:
        result["response"] = alice.post("/v1/demonstrations/import", content=body, headers=CSV)

    importer = threading.Thread(target=run_import)
    importer.start()
    latencies: list[float] = []
    try:
        # Bob writes for as long as the import runs (validation, blobs and every batch).
        while importer.is_alive() or not latencies:
            start = time.monotonic()
            response = bob.post("/v1/drivers", json={"name": f"b{len(latencies)}"})
            latencies.append(time.monotonic() - start)
            assert response.status_code == 201, response.text
    finally:
        importer.join(300)
    response = result["response"]
    assert response.status_code == 201, response.text
    assert response.json()["count"] == 10_000
    # The bound: one 18 s transaction held these for seconds (30 s and they fail).
    assert max(latencies) < 5.0, f"bob's slowest write took {max(latencies):.1f} s"
    assert bob.get("/v1/drivers").json()["count"] == len(latencies)


def test_an_import_that_fails_midway_leaves_nothing(app_client, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setattr(demonstrations, "IMPORT_BATCH", 2)
    real_store = demonstrations._store
    calls = {"n": 0}

    def failing_store(*args: Any, **kwargs: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == 5:  # in the third batch, after two were committed
            raise RuntimeError("disk gone")
        return real_store(*args, **kwargs)

    monkeypatch.setattr(demonstrations, "_store", failing_store)
    with pytest.raises(RuntimeError):
        app_client.post("/v1/demonstrations/import", content=_multi_driver_csv(6), headers=CSV)
    assert app_client.get("/v1/demonstrations").json()["count"] == 0
    assert app_client.get("/v1/drivers").json()["count"] == 0
    blobs = app_client.app.state.services.blobs.root
    assert not [p for p in blobs.rglob("*") if p.is_file()], "the import's blobs stayed on disk"


@pytest.fixture
def small_quota(tmp_path: Path):  # type: ignore[no-untyped-def]
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.config import Settings

    settings = Settings(
        data_dir=tmp_path / "quota",
        admin_key=ADMIN_KEY,
        executor="none",
        max_account_demonstrations=3,
        max_account_rows=10_000,
        max_account_bytes=1_000_000,
    )
    with TestClient(create_app(settings)) as client:
        client.headers["Authorization"] = f"Bearer {ADMIN_KEY}"
        yield client


def _state(client) -> tuple[int, int, set[str]]:  # type: ignore[no-untyped-def]
    blobs = client.app.state.services.blobs.root
    return (
        client.get("/v1/demonstrations").json()["count"],
        client.get("/v1/drivers").json()["count"],
        {p.name for p in blobs.rglob("*") if p.is_file()},
    )


def test_account_quotas_refuse_before_anything_is_written(small_quota) -> None:  # type: ignore[no-untyped-def]
    client = small_quota
    driver = client.post("/v1/drivers", json={"name": "a"}).json()["id"]
    url = f"/v1/drivers/{driver}/demonstrations"
    before = _state(client)
    # An import over the demonstrations cap changes nothing (no driver, row or blob).
    response = client.post("/v1/demonstrations/import", content=_multi_driver_csv(4), headers=CSV)
    assert response.status_code == 413, response.text
    assert (
        "account quota" in response.json()["detail"]
        and "demonstrations" in response.json()["detail"]
    )
    assert _state(client) == before
    # Rows: 20,000 rows is under the upload cap but over the account's 10,000.
    big = idm_follower(20_000).to_csv(index=False).encode()
    response = client.post(url, content=big, headers=CSV)
    assert response.status_code == 413 and "rows" in response.json()["detail"]
    assert _state(client) == before
    for seed in range(3):
        frame = idm_follower(50, seed=seed)
        assert client.post(url, content=frame.to_csv(index=False), headers=CSV).status_code == 201
    full = _state(client)
    response = client.post(url, content=idm_follower(50, seed=9).to_csv(index=False), headers=CSV)
    assert response.status_code == 413 and "3 demonstrations" in response.json()["detail"]
    assert _state(client) == full


# Findings 5 and 6: hostile values in uploads are 422 naming the column.


def _json_with(column: str, value: Any) -> bytes:
    records = idm_follower(50).to_dict(orient="records")
    records[3][column] = value
    return json.dumps(records).encode()


@pytest.mark.parametrize(
    ("column", "value", "why"),
    [
        ("gap", 10**400, "beyond the bound"),
        ("t", 10**400, "beyond the bound"),
        ("speed", 10**400, "beyond the bound"),
        ("speed", True, "true/false"),
        ("gap", 1e200, "beyond the bound"),
        ("gap", 20_000.0, "beyond the bound of 10000 m"),
        ("x", 1e300, "beyond the bound"),
        ("speed", [1], "not a number"),
        ("speed", {"a": 1}, "not a number"),
    ],
)
def test_hostile_json_values_are_422_naming_the_column(app_client, column, value, why) -> None:  # type: ignore[no-untyped-def]
    driver = app_client.post("/v1/drivers", json={"name": "a"}).json()["id"]
    response = app_client.post(
        f"/v1/drivers/{driver}/demonstrations",
        content=_json_with(column, value),
        headers={"Content-Type": "application/json"},
    )
    assert response.status_code == 422, response.text
    body = response.json()
    assert body["error"] == "invalid_demonstration"
    assert f"column {column!r}, row 3" in body["detail"] and why in body["detail"]
    assert app_client.get("/v1/demonstrations").json()["count"] == 0


def test_a_whole_boolean_column_is_refused(app_client) -> None:  # type: ignore[no-untyped-def]
    driver = app_client.post("/v1/drivers", json={"name": "a"}).json()["id"]
    records = idm_follower(50).assign(speed=True).to_dict(orient="records")
    response = app_client.post(
        f"/v1/drivers/{driver}/demonstrations",
        content=json.dumps(records),
        headers={"Content-Type": "application/json"},
    )
    assert response.status_code == 422 and "true/false" in response.json()["detail"]


@pytest.mark.parametrize("key", ["driver_id", "episode_id"])
def test_imported_ids_longer_than_a_driver_name_are_refused(app_client, key: str) -> None:  # type: ignore[no-untyped-def]
    frame = idm_follower(20).assign(driver_id="d", episode_id="e")
    frame.loc[5, key] = "x" * 5000
    response = app_client.post(
        "/v1/demonstrations/import", content=frame.to_csv(index=False), headers=CSV
    )
    assert response.status_code == 422, response.text
    assert f"column {key!r}, row 5" in response.json()["detail"]
    assert "at most 200" in response.json()["detail"]
    assert app_client.get("/v1/drivers").json()["count"] == 0


def test_imported_rows_without_ids_are_refused_not_dropped(app_client) -> None:  # type: ignore[no-untyped-def]
    frame = idm_follower(20).assign(driver_id="d", episode_id="e")
    frame.loc[7, "driver_id"] = None
    response = app_client.post(
        "/v1/demonstrations/import", content=frame.to_csv(index=False), headers=CSV
    )
    assert response.status_code == 422 and "row 7" in response.json()["detail"]


def test_a_missing_driver_is_404_before_the_body_is_parsed(app_client, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    def no_parsing(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("the body was parsed")

    monkeypatch.setattr(demo_format, "read_table", no_parsing)
    response = app_client.post(
        "/v1/drivers/drv_missing/demonstrations", content=b"\x00garbage", headers=PARQUET
    )
    assert response.status_code == 404 and response.json()["error"] == "not_found"


@pytest.mark.sumo
def test_session_saves_and_persona_recordings_count_against_the_quota(small_quota) -> None:  # type: ignore[no-untyped-def]
    client = small_quota
    driver = client.post("/v1/drivers", json={"name": "q"}).json()["id"]
    for seed in range(3):  # fill the cap of three demonstrations
        answer = client.post(
            f"/v1/drivers/{driver}/demonstrations",
            content=idm_follower(50, seed=seed).to_csv(index=False),
            headers=CSV,
        )
        assert answer.status_code == 201, answer.text
    before = _state(client)
    # A persona recording is refused before its simulation, a session save at storing.
    persona = client.post(f"/v1/drivers/{driver}/demonstrations/persona", json={"duration_s": 5})
    assert persona.status_code == 413, persona.text
    session = client.post("/v1/sessions", json={"scenario": "leader_replay"}).json()["id"]
    try:
        client.post(f"/v1/sessions/{session}/step", json={"acceleration": 0.0, "steps": 20})
        saved = client.post(f"/v1/sessions/{session}/demonstration", json={"driver_id": driver})
        assert saved.status_code == 413, saved.text
    finally:
        client.delete(f"/v1/sessions/{session}")
    assert _state(client) == before
