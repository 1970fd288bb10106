"""End to end through ``persona serve`` on loopback: real SUMO, real SQLite, the client."""

from __future__ import annotations

import hashlib
import io
import signal

import numpy as np
import pandas as pd
import pytest
from persona_client import AuthenticationError, NotFoundError, RateLimitError

from service.domain import demo_format
from tests.conftest import idm_follower, start_service
from tests.support import wait_gone, wait_until

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


def multi_driver_csv() -> bytes:
    parts = []
    for i, (driver, episode) in enumerate([("ring-a", "a1"), ("ring-a", "a2"), ("ring-b", "b1")]):
        part = idm_follower(300, T=1.0 + 0.5 * i, seed=i)
        part.insert(0, "episode_id", episode)
        part.insert(0, "driver_id", driver)
        parts.append(part)
    return pd.concat(parts).to_csv(index=False).encode()


def test_user_journey(service) -> None:  # type: ignore[no-untyped-def]
    admin = service.client()
    alice_account = admin.create_account("alice")
    alice = service.client(alice_account.api_key)

    driver = alice.create_driver("alice-1", "drives the ring")
    scenarios = {s["name"] for s in alice.list_scenarios().data}
    assert {
        "ring_road",
        "highway_straight",
        "leader_replay",
        "urban_arterial",
        "highway_merge",
    } <= scenarios

    # Drive 30 s of ring_road with pedals, half over REST, half over the WebSocket,
    # like a person: throttle while the gap is long, brake when it gets short.
    session = alice.create_session("ring_road", seed=3, driver_id=driver.id)
    assert session.alive and session.pid

    def pedals(obs: dict) -> dict:
        desired = 4.0 + 1.5 * obs["speed"]
        if obs["gap"] is None or obs["gap"] > desired:
            return {"throttle": 0.3, "brake": 0.0}
        return {"throttle": 0.0, "brake": min(1.0, 0.1 + (desired - obs["gap"]) / 10)}

    observations = [session.observation]
    for _ in range(150):
        observations.append(alice.step(session.id, **pedals(observations[-1])))
    with alice.stream(session.id) as stream:
        for _ in range(150):
            observations.append(stream.step(**pedals(observations[-1])))
    assert not any(o["collision"] for o in observations)
    assert observations[-1]["t"] == pytest.approx(observations[0]["t"] + 30.0, abs=1e-6)
    assert all("requested_accel" in o and "accel" in o for o in observations)
    demo = alice.save_session_demonstration(session.id, driver.id, name="ring drive")
    assert demo.source == "session" and demo.rows >= 300
    assert {"throttle", "brake", "requested_accel", "accel"} <= set(demo.columns)
    alice.delete_session(session.id)
    assert wait_gone(session.pid)

    # A synthetic IDM persona behind the leader_replay leader, 120 s.
    persona = alice.record_persona(
        driver.id,
        model="IDM",
        params={"tau": 1.2, "accel": 1.5},
        duration_s=120,
        scenario="leader_replay",
        seed=1,
    )
    assert persona.source == "persona" and persona.duration_s == pytest.approx(120, abs=0.5)
    assert persona.stats["gap"]["min"] > 0

    # A multi-driver car-following CSV: one driver per driver_id.
    imported = alice.import_demonstrations(multi_driver_csv(), format="csv")
    assert imported.count == 3
    assert sorted(d.driver.name for d in imported.drivers) == ["ring-a", "ring-b"]

    # Download gives back what went in: the canonical Parquet of the upload.
    frame = idm_follower(400, seed=9)
    uploaded = alice.upload_demonstration(
        driver.id, demo_format.to_parquet(frame), format="parquet"
    )
    data = alice.download_demonstration(uploaded.id)
    expected = demo_format.validate(frame, max_rows=10**6).parquet
    assert (
        hashlib.sha256(data).hexdigest() == uploaded.sha256 == hashlib.sha256(expected).hexdigest()
    )
    pd.testing.assert_frame_equal(pd.read_parquet(io.BytesIO(data))[frame.columns], frame)

    # A second account sees none of it.
    bob = service.client(admin.create_account("bob").api_key)
    assert bob.list_drivers().count == 0
    assert bob.list_demonstrations().count == 0
    with pytest.raises(NotFoundError):
        bob.get_demonstration(uploaded.id)
    with pytest.raises(NotFoundError):
        bob.get_driver(driver.id)
    with pytest.raises(AuthenticationError):
        service.client("pk_wrong").list_drivers()
    assert alice.list_demonstrations().count == 6


def test_applied_acceleration_is_exact_over_the_api(service) -> None:  # type: ignore[no-untyped-def]
    client = service.client()
    session = client.create_session("highway_straight", seed=1, ego={"depart_speed": 10.0})
    try:
        speeds, applied = [], []
        rng = np.random.default_rng(0)
        with client.stream(session.id) as stream:
            obs = stream.step(acceleration=0.0)
            for a in rng.uniform(-4, 4, 200):
                speeds.append(obs["speed"])
                obs = stream.step(acceleration=float(a))
                applied.append(obs["accel"])
                assert obs["requested_accel"] == pytest.approx(a)
            speeds.append(obs["speed"])
        v, a = np.array(speeds), np.array(applied)
        np.testing.assert_allclose(v[1:], v[:-1] + a * session.step_length, atol=1e-6)
        big = client.step(session.id, acceleration=50.0)
        assert big["requested_accel"] == 50.0 and big["accel"] < 50.0
    finally:
        client.delete_session(session.id)


def test_session_limits_and_cleanup(tmp_path) -> None:  # type: ignore[no-untyped-def]
    running = start_service(
        tmp_path / "data",
        env={
            "PERSONA_EXECUTOR": "none",
            "PERSONA_MAX_SESSIONS": "2",
            "PERSONA_MAX_SESSIONS_PER_ACCOUNT": "2",
            "PERSONA_SESSION_IDLE_TIMEOUT_S": "3",
        },
    )
    try:
        client = running.client()
        first = client.create_session("leader_replay")
        second = client.create_session("ring_road")
        with pytest.raises(RateLimitError) as excinfo:
            client.create_session("ring_road")
        assert "maximum" in str(excinfo.value.detail)
        # Idle sessions time out and their SUMO ends with them.
        wait_until(lambda: client.list_sessions().count == 0, 15, every=0.5)
        assert wait_gone(first.pid) and wait_gone(second.pid)
        # When the service stops, its sessions' SUMO processes stop too.
        live = [client.create_session("ring_road").pid for _ in range(2)]
        running.process.send_signal(signal.SIGTERM)
        running.process.wait(30)
        assert all(wait_gone(pid) for pid in live)
    finally:
        running.stop()


def test_service_killed_hard_leaves_no_sumo(tmp_path) -> None:  # type: ignore[no-untyped-def]
    running = start_service(tmp_path / "data", env={"PERSONA_EXECUTOR": "none"})
    try:
        pid = running.client().create_session("ring_road").pid
        running.process.kill()
        running.process.wait(10)
        assert wait_gone(pid, timeout=15)
    finally:
        running.stop()
