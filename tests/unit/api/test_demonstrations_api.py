"""Demonstration upload, validation and storage through the API (in-process app)."""

from __future__ import annotations

import hashlib
import io
import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from service.domain import demo_format
from tests.conftest import idm_follower


def csv_bytes(frame: pd.DataFrame) -> bytes:
    return frame.to_csv(index=False).encode()


@pytest.fixture
def driver(app_client) -> str:  # type: ignore[no-untyped-def]
    return app_client.post("/v1/drivers", json={"name": "alice"}).json()["id"]


def store_state(app_client) -> tuple[int, int]:  # type: ignore[no-untyped-def]
    services = app_client.app.state.services
    blobs = sum(1 for p in services.blobs.root.rglob("*") if p.is_file())
    return app_client.get("/v1/demonstrations").json()["count"], blobs


def upload(app_client, driver: str, data: bytes, fmt: str = "csv"):  # type: ignore[no-untyped-def]
    ctype = {
        "csv": "text/csv",
        "parquet": "application/vnd.apache.parquet",
        "json": "application/json",
    }[fmt]
    return app_client.post(
        f"/v1/drivers/{driver}/demonstrations", content=data, headers={"Content-Type": ctype}
    )


def test_upload_round_trip_in_every_format(app_client, driver) -> None:  # type: ignore[no-untyped-def]
    frame = idm_follower(200)
    expected = demo_format.validate(frame, max_rows=10_000).parquet
    bodies = {
        "csv": csv_bytes(frame),
        "json": json.dumps(frame.to_dict(orient="records")).encode(),
        "parquet": demo_format.to_parquet(frame),
    }
    shas = set()
    for fmt, body in bodies.items():
        response = upload(app_client, driver, body, fmt)
        demo = response.json()
        # The same canonical content twice for one driver is one demonstration (200).
        assert response.status_code == (200 if demo["sha256"] in shas else 201), response.text
        shas.add(demo["sha256"])
        assert demo["rows"] == 200 and demo["dt"] == pytest.approx(0.1)
        assert demo["stats"]["speed"]["max"] == pytest.approx(frame.speed.max(), abs=1e-6)
        download = app_client.get(f"/v1/demonstrations/{demo['id']}/download")
        assert hashlib.sha256(download.content).hexdigest() == demo["sha256"]
    # CSV float printing may round in the last digit; Parquet and JSON are exact.
    assert hashlib.sha256(expected).hexdigest() in shas
    csv = app_client.get(f"/v1/demonstrations/{demo['id']}/download", params={"format": "csv"})
    back = pd.read_csv(io.BytesIO(csv.content))
    np.testing.assert_allclose(back.gap.to_numpy(), frame.gap.to_numpy(), rtol=1e-12)


def test_accel_is_derived_when_absent(app_client, driver) -> None:  # type: ignore[no-untyped-def]
    frame = idm_follower(100).drop(columns=["accel"])
    demo = upload(app_client, driver, csv_bytes(frame)).json()
    data = pq.read_table(
        io.BytesIO(app_client.get(f"/v1/demonstrations/{demo['id']}/download").content)
    ).to_pandas()
    v = data.speed.to_numpy()
    np.testing.assert_allclose(v[:-1] + data.accel.to_numpy()[:-1] * 0.1, v[1:], atol=1e-9)


def test_standstill_noise_is_kept_and_counted(app_client, driver) -> None:  # type: ignore[no-untyped-def]
    frame = idm_follower(100)
    frame.loc[5, "speed"] = -0.3
    demo = upload(app_client, driver, csv_bytes(frame)).json()
    assert demo["stats"]["negative_speed_rows"] == 1


def _bad(kind: str) -> tuple[pd.DataFrame | bytes, str]:
    frame = idm_follower(100)
    if kind == "missing":
        return frame.drop(columns=["gap"]), "'gap' is missing"
    if kind == "nan":
        frame.loc[7, "speed"] = np.nan
        return frame, "'speed', row 7"
    if kind == "inf":
        frame.loc[8, "leader_speed"] = np.inf
        return frame, "'leader_speed', row 8"
    if kind == "non_monotonic":
        frame.loc[20, "t"] = frame.loc[18, "t"]
        return frame, "'t', row 20"
    if kind == "irregular":
        frame.loc[30:, "t"] += 0.05
        return frame, "'t', row 30"
    if kind == "negative_gap":
        frame.loc[40, "gap"] = -1.0
        return frame, "'gap', row 40"
    if kind == "impossible_speed":
        frame.loc[50, "speed"] = -5.0
        return frame, "'speed', row 50"
    if kind == "kmh":
        frame["speed"] *= 3.6 * 3
        frame["leader_speed"] *= 3.6 * 3
        return frame, "km/h"
    if kind == "text":
        return frame.astype({"gap": object}).assign(
            gap=lambda f: f.gap.where(f.index != 3, "x")
        ), "'gap', row 3"
    if kind == "garbage":
        return b"\x00\x01 not a table", "could not read"
    raise AssertionError(kind)


@pytest.mark.parametrize(
    "kind",
    [
        "missing",
        "nan",
        "inf",
        "non_monotonic",
        "irregular",
        "negative_gap",
        "impossible_speed",
        "kmh",
        "text",
    ],
)
def test_bad_files_are_refused_whole(app_client, driver, kind: str) -> None:  # type: ignore[no-untyped-def]
    before = store_state(app_client)
    frame, message = _bad(kind)
    body = frame if isinstance(frame, bytes) else csv_bytes(frame)
    response = upload(app_client, driver, body)
    assert response.status_code == 422, response.text
    assert response.json()["error"] == "invalid_demonstration"
    assert message in response.json()["detail"]
    assert store_state(app_client) == before


def test_garbage_parquet_is_refused(app_client, driver) -> None:  # type: ignore[no-untyped-def]
    before = store_state(app_client)
    response = upload(app_client, driver, b"\x00\x01 not a table", "parquet")
    assert response.status_code == 422 and "could not read" in response.json()["detail"]
    assert store_state(app_client) == before


def test_too_many_rows_and_bytes_answer_413(app_client, driver) -> None:  # type: ignore[no-untyped-def]
    before = store_state(app_client)
    # Limit in the fixture: 5000 rows. Constant columns keep the Parquet small.
    many = pd.DataFrame(
        {"t": np.arange(6000) * 0.1, "speed": 0.0, "gap": 10.0, "leader_speed": 0.0}
    )
    response = upload(app_client, driver, demo_format.to_parquet(many), "parquet")
    assert response.status_code == 413 and "rows" in response.json()["detail"]
    big = csv_bytes(idm_follower(5000))  # > 200 kB limit of the fixture
    assert len(big) > 200_000
    response = upload(app_client, driver, big)
    assert response.status_code == 413 and "bytes" in response.json()["detail"]
    assert store_state(app_client) == before


def test_multi_driver_import_is_all_or_nothing(app_client) -> None:  # type: ignore[no-untyped-def]
    parts = []
    for i, driver_id in enumerate(["d1", "d1", "d2"]):
        part = idm_follower(80, seed=i)
        part.insert(0, "episode_id", f"e{i}")
        part.insert(0, "driver_id", driver_id)
        parts.append(part)
    good = pd.concat(parts)
    bad = good.copy()
    bad.iloc[200, bad.columns.get_loc("gap")] = -3.0  # episode e2, row 40 of it
    before = store_state(app_client)
    response = app_client.post(
        "/v1/demonstrations/import", content=csv_bytes(bad), headers={"Content-Type": "text/csv"}
    )
    assert response.status_code == 422
    assert "'d2'" in response.json()["detail"] and "row 40" in response.json()["detail"]
    assert store_state(app_client) == before
    assert app_client.get("/v1/drivers").json()["count"] == 0

    response = app_client.post(
        "/v1/demonstrations/import", content=csv_bytes(good), headers={"Content-Type": "text/csv"}
    )
    assert response.status_code == 201, response.text
    result = response.json()
    assert result["count"] == 3
    assert sorted(d["driver"]["name"] for d in result["drivers"]) == ["d1", "d2"]
    # Importing again reuses the drivers by name.
    app_client.post(
        "/v1/demonstrations/import", content=csv_bytes(good), headers={"Content-Type": "text/csv"}
    )
    assert app_client.get("/v1/drivers").json()["count"] == 2


def test_single_upload_refuses_multi_driver_file(app_client, driver) -> None:  # type: ignore[no-untyped-def]
    frame = idm_follower(50).assign(driver_id="x", episode_id="y")
    response = upload(app_client, driver, csv_bytes(frame))
    assert response.status_code == 422 and "/v1/demonstrations/import" in response.json()["detail"]


def test_demonstration_delete_and_404(app_client, driver) -> None:  # type: ignore[no-untyped-def]
    demo = upload(app_client, driver, csv_bytes(idm_follower(50))).json()
    assert app_client.delete(f"/v1/demonstrations/{demo['id']}").status_code == 204
    assert app_client.get(f"/v1/demonstrations/{demo['id']}").status_code == 404
    assert upload(app_client, "drv_missing", csv_bytes(idm_follower(50))).status_code == 404
