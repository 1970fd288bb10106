"""Sessions, the WebSocket and session quotas (hardening review, findings 3, 5 and 6).

Each test replays an attack of the review. Before the fix: the WebSocket stepped SUMO on the
event loop (one client stalled /v1/health for everybody), 50 REST steps on one session took
every thread of the pool, bad start values and bad frames gave 500s or killed the connection,
session limits were global, persona recordings started SUMO outside them, and WebSocket
refusals were a bare HTTP 403.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from tests.conftest import ADMIN_KEY
from tests.support import wait_until

STEP_CAP = 1000


@pytest.fixture
def make_client(tmp_path: Path) -> Iterator[Any]:
    """An in-process app with chosen settings (no job executor, SQLite)."""
    from service.app import create_app
    from service.config import Settings

    opened: list[TestClient] = []

    def make(**settings: Any) -> TestClient:
        app = create_app(
            Settings(
                data_dir=tmp_path / f"data{len(opened)}",
                admin_key=ADMIN_KEY,
                executor="none",
                **settings,
            )
        )
        client = TestClient(app)
        client.__enter__()
        client.headers["Authorization"] = f"Bearer {ADMIN_KEY}"
        opened.append(client)
        return client

    yield make
    for client in opened:
        client.__exit__(None, None, None)


def _account(client: TestClient, name: str) -> dict[str, str]:
    created = client.post("/v1/accounts", json={"name": name})
    assert created.status_code == 201, created.text
    return {"Authorization": f"Bearer {created.json()['api_key']}"}


def _no_sessions(client: TestClient) -> None:
    assert client.get("/v1/sessions").json()["count"] == 0


# Finding 5: start values SUMO refuses were 500s ------------------------------------------------


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"scenario": "ring_road", "ego": {"depart_lane": 10}}, "ego.depart_lane"),
        ({"scenario": "highway_merge", "ego": {"depart_lane": 1}}, "ego.depart_lane"),
        ({"scenario": "ring_road", "ego": {"depart_speed": 60}}, "depart_speed"),
        ({"scenario": "ring_road", "ego": {"depart_pos": 1e9}}, "depart_pos"),
        ({"scenario": "leader_replay", "ego": {"depart_pos": 19990}}, "ego.depart_pos"),
        ({"scenario": "ring_road", "leader_profile": [10]}, "leader_profile"),
        ({"scenario": "leader_replay", "leader_profile": [1e300]}, "leader_profile"),
        ({"scenario": "leader_replay", "leader_profile": [-1]}, "leader_profile"),
    ],
)
def test_bad_start_values_are_422_naming_the_field(app_client, body, field) -> None:  # type: ignore[no-untyped-def]
    answer = app_client.post("/v1/sessions", json=body)
    assert answer.status_code == 422, answer.text
    payload = answer.json()
    assert payload["error"] == "invalid_input"
    assert field in str(payload["detail"])
    _no_sessions(app_client)


@pytest.mark.sumo
def test_a_start_sumo_refuses_is_422_naming_the_field(app_client) -> None:  # type: ignore[no-untyped-def]
    # ring_road's cars stand bumper to bumper at the start: only SUMO can tell that this
    # position is taken, and its refusal of a client-chosen value is the client's error.
    answer = app_client.post(
        "/v1/sessions", json={"scenario": "ring_road", "ego": {"depart_pos": 64}}
    )
    assert answer.status_code == 422, answer.text
    assert "ego.depart_pos" in answer.json()["detail"]
    _no_sessions(app_client)


def test_a_step_message_is_capped(app_client) -> None:  # type: ignore[no-untyped-def]
    # Before: 10,000 steps per message, 5 of which stalled the event loop for 4.2 s.
    from persona_client.models import MAX_STEPS_PER_MESSAGE, StepCommand

    assert MAX_STEPS_PER_MESSAGE == STEP_CAP
    with pytest.raises(ValueError, match="less than or equal"):
        StepCommand.model_validate({"steps": 10_000})


# Persona recordings: leader_profile bounds and an honest duration ------------------------------


def test_persona_leader_profile_and_duration_are_checked_before_sumo(app_client) -> None:  # type: ignore[no-untyped-def]
    driver = app_client.post("/v1/drivers", json={"name": "p"}).json()["id"]
    url = f"/v1/drivers/{driver}/demonstrations/persona"
    huge = app_client.post(url, json={"duration_s": 5, "leader_profile": [1e300]})
    assert huge.status_code == 422 and "leader_profile" in huge.text
    # The documented maximum failed after minutes with "Vehicle 'leader' is not known": the
    # replayed leader leaves the 20 km road after ~2450 s. Now the answer says so at once.
    started = time.perf_counter()
    long = app_client.post(url, json={"duration_s": 7200})
    assert long.status_code == 422, long.text
    assert "duration_s" in long.json()["detail"] and "leaves" in long.json()["detail"]
    assert time.perf_counter() - started < 5  # refused before any SUMO ran
    beyond_end = app_client.post(url, json={"duration_s": 7200, "scenario": "highway_straight"})
    assert beyond_end.status_code == 422 and "duration_s" in beyond_end.text
    no_leader = app_client.post(url, json={"scenario": "ring_road", "leader_profile": [10]})
    assert no_leader.status_code == 422 and "leader_profile" in no_leader.text


@pytest.mark.sumo
def test_the_replay_ends_cleanly_when_the_leader_leaves_the_road() -> None:
    from service.sim.worker import SessionProcess

    # 70 m/s for 300 s is 21 km: the leader drives off the 20 km road mid-session.
    with SessionProcess.start("leader_replay", leader_profile=[30.0, 70.0]) as sp:
        for _ in range(4):
            obs = sp.step(steps=1000)
        assert obs["done"] is True
        assert sp.step()["done"] is True  # and stays done, no "Vehicle 'leader' is not known"


@pytest.mark.sumo
@pytest.mark.slow
def test_the_stated_persona_maximum_records(make_client) -> None:  # type: ignore[no-untyped-def]
    app_client = make_client()
    driver = app_client.post("/v1/drivers", json={"name": "p"}).json()["id"]
    url = f"/v1/drivers/{driver}/demonstrations/persona"
    refused = app_client.post(url, json={"duration_s": 7200}).json()["detail"]
    longest = float(refused.split("after about ")[1].split(" s")[0]) - 10
    recorded = app_client.post(url, json={"duration_s": longest})
    assert recorded.status_code == 201, recorded.text
    assert recorded.json()["duration_s"] == pytest.approx(longest, abs=0.2)


# Finding 5: the WebSocket answers bad frames and keeps the connection --------------------------


@pytest.mark.sumo
def test_bad_frames_get_an_error_message_and_the_connection_stays(app_client) -> None:  # type: ignore[no-untyped-def]
    session = app_client.post("/v1/sessions", json={"scenario": "leader_replay"}).json()["id"]
    headers = {"Authorization": f"Bearer {ADMIN_KEY}"}
    with app_client.websocket_connect(f"/v1/sessions/{session}/stream", headers=headers) as ws:
        for frame in (
            {"acceleration": 1, "throttle": 1},
            {"realtime": 5},
            {"realtime": [1]},
            {"realtime": {"rate_hz": "fast"}},
            {"steps": 10_000},
            {"acceleration": True, "brake": "x"},
            [1, 2],
        ):
            ws.send_json(frame)
            answer = ws.receive_json()
            assert set(answer) >= {"error", "detail"} and isinstance(answer["detail"], str), (
                frame,
                answer,
            )
        ws.send_bytes(b"\x00\x01binary")
        answer = ws.receive_json()
        assert answer["error"] == "bad_request" and "binary" in answer["detail"]
        ws.send_text("x" * 100_000)
        assert ws.receive_json()["error"] == "bad_request"
        ws.send_json({"acceleration": 0.5})
        observation = ws.receive_json()
        assert observation["accel"] == pytest.approx(0.5)
    app_client.delete(f"/v1/sessions/{session}")


# Finding 6: WebSocket refusals are close codes, not an HTTP 403 --------------------------------


def _close_code(client: TestClient, path: str, headers: dict[str, str]) -> int:
    with (
        client.websocket_connect(path, headers=headers) as ws,
        pytest.raises(WebSocketDisconnect) as closed,
    ):
        ws.receive_json()
    return closed.value.code


def test_websocket_refusals_are_documented_close_codes(make_client) -> None:  # type: ignore[no-untyped-def]
    client = make_client(max_streams_per_account=1)
    path = "/v1/sessions/ses_missing/stream"
    del client.headers["Authorization"]
    assert _close_code(client, path, {}) == 4401
    assert _close_code(client, path, {"Authorization": "Bearer pk_wrong"}) == 4401
    assert _close_code(client, path, {"Authorization": f"Bearer {ADMIN_KEY}"}) == 4404


@pytest.mark.sumo
def test_too_many_streams_close_with_4429(make_client) -> None:  # type: ignore[no-untyped-def]
    client = make_client(max_streams_per_account=1)
    session = client.post("/v1/sessions", json={"scenario": "leader_replay"}).json()["id"]
    path = f"/v1/sessions/{session}/stream"
    headers = {"Authorization": f"Bearer {ADMIN_KEY}"}
    with client.websocket_connect(path, headers=headers) as first:
        first.send_json({"acceleration": 0.0})
        assert "t" in first.receive_json()
        assert _close_code(client, path, headers) == 4429
    client.delete(f"/v1/sessions/{session}")


# Finding 6: session limits per account; persona recordings count -----------------------------


@pytest.mark.sumo
def test_session_limits_are_per_account_and_recordings_count(make_client) -> None:  # type: ignore[no-untyped-def]
    client = make_client(max_sessions=2, max_sessions_per_account=1)
    alice, bob, carol = (_account(client, n) for n in ("alice", "bob", "carol"))
    first = client.post("/v1/sessions", json={"scenario": "leader_replay"}, headers=alice)
    assert first.status_code == 201, first.text
    # Before: one account could take every place; now alice is at her limit, bob is not.
    again = client.post("/v1/sessions", json={"scenario": "leader_replay"}, headers=alice)
    assert again.status_code == 429 and "per account" in again.json()["detail"]
    # A persona recording is a SUMO too: it no longer starts outside the limit.
    driver = client.post("/v1/drivers", json={"name": "a"}, headers=alice).json()["id"]
    persona = client.post(
        f"/v1/drivers/{driver}/demonstrations/persona", json={"duration_s": 5}, headers=alice
    )
    assert persona.status_code == 429, persona.text
    assert (
        client.post("/v1/sessions", json={"scenario": "leader_replay"}, headers=bob).status_code
        == 201
    )
    # The global cap is kept.
    full = client.post("/v1/sessions", json={"scenario": "leader_replay"}, headers=carol)
    assert full.status_code == 429 and "service's maximum" in full.json()["detail"]
    client.delete(f"/v1/sessions/{first.json()['id']}", headers=alice)
    recorded = client.post(
        f"/v1/drivers/{driver}/demonstrations/persona", json={"duration_s": 5}, headers=alice
    )
    assert recorded.status_code == 201, recorded.text


def test_a_running_recording_holds_its_place() -> None:
    from service.domain.sessions import SessionPool
    from service.errors import TooManyRequests

    pool = SessionPool(max_sessions=4, idle_timeout_s=60, startup_timeout_s=60, max_per_account=2)
    with pool.reserve("acc_a"), pool.reserve("acc_a"):
        with pytest.raises(TooManyRequests, match="per account"), pool.reserve("acc_a"):
            pass
        with (
            pool.reserve("acc_b"),
            pool.reserve("acc_b"),
            pytest.raises(TooManyRequests, match="service's maximum"),
            pool.reserve("acc_c"),
        ):
            pass
    with pool.reserve("acc_a"):
        pass  # places come back when recordings end


# Finding 3: rate limits per account ---------------------------------------------------------


@pytest.mark.sumo
def test_steps_and_messages_are_rate_limited_per_account(make_client) -> None:  # type: ignore[no-untyped-def]
    client = make_client(session_messages_per_s=0.01, session_messages_burst=10)
    bob = _account(client, "bob")
    session = client.post("/v1/sessions", json={"scenario": "leader_replay"}).json()["id"]
    answers = [client.post(f"/v1/sessions/{session}/step", json={}).status_code for _ in range(12)]
    assert answers[:10] == [200] * 10 and answers[10:] == [429, 429]
    limited = client.post(f"/v1/sessions/{session}/step", json={}).json()
    assert limited["error"] == "too_many_requests" and "per second" in limited["detail"]
    headers = {"Authorization": f"Bearer {ADMIN_KEY}"}
    with client.websocket_connect(f"/v1/sessions/{session}/stream", headers=headers) as ws:
        ws.send_json({"acceleration": 0.0})
        assert ws.receive_json()["error"] == "too_many_requests"  # a message, not a close
    # Another account has its own budget.
    mine = client.post("/v1/sessions", json={"scenario": "leader_replay"}, headers=bob).json()["id"]
    assert client.post(f"/v1/sessions/{mine}/step", json={}, headers=bob).status_code == 200


def test_the_step_budget_counts_steps() -> None:
    from service.domain.sessions import TokenBucket

    bucket = TokenBucket(rate=1e-6, burst=2000)
    assert bucket.take(1000) and bucket.take(1000) and not bucket.take(1)


# Finding 3: the event loop never runs SUMO (through the real service) ------------------------


def _p99_ms(latencies: list[float]) -> float:
    return float(np.percentile(np.asarray(latencies) * 1000.0, 99))


def _figures(latencies: list[float]) -> str:
    return f"p99 {_p99_ms(latencies):.1f} ms, max {max(latencies) * 1e3:.1f} ms"


def _probe(url: str, path: str, headers: dict[str, str], count: int) -> list[float]:
    latencies = []
    with httpx.Client(base_url=url, headers=headers, timeout=30) as http:
        for _ in range(count):
            started = time.perf_counter()
            answer = http.get(path)
            latencies.append(time.perf_counter() - started)
            assert answer.status_code == 200, answer.text
            time.sleep(0.005)  # the probe's pace (200/s), not a wait for anything
    return latencies


# The load runs in its own process: client threads in the probing process would compete with
# the probe for its GIL and inflate the latencies measured.
LOAD = """
import sys, threading, time
from pathlib import Path
import httpx
from persona_client import Client

url, key, mode, arg, progress = sys.argv[1:6]
done = [0]

def report():
    while True:
        Path(progress).write_text(str(done[0]))
        time.sleep(0.05)  # the progress file's pace, not a wait

threading.Thread(target=report, daemon=True).start()
if mode == "ws":  # stream ring_road sessions lock-step, `arg` steps per message
    steps = int(arg)
    with Client(url, api_key=key) as client:
        while True:
            session = client.create_session("ring_road")
            with client.stream(session.id) as stream:
                while not stream.step(acceleration=0.0, steps=steps)["done"]:
                    done[0] += 1
            client.delete_session(session.id)
else:  # 50 threads POST steps to the session `arg` (~50 ms of ring_road each)
    def hammer():
        with httpx.Client(base_url=url, headers={"Authorization": "Bearer " + key}) as http:
            while True:
                answer = http.post(f"/v1/sessions/{arg}/step", json={"steps": 500}, timeout=60)
                assert answer.status_code == 200, answer.text
                done[0] += 1
    threads = [threading.Thread(target=hammer, daemon=True) for _ in range(50)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
"""


def _load(
    service: Any, tmp_path: Path, mode: str, arg: Any
) -> tuple[subprocess.Popen[bytes], Path]:
    progress = tmp_path / f"progress-{mode}-{arg}"
    process = subprocess.Popen(
        [sys.executable, "-c", LOAD, service.url, ADMIN_KEY, mode, str(arg), str(progress)]
    )
    return process, progress


def _progress(progress: Path) -> int:
    try:
        return int(progress.read_text() or 0)
    except (OSError, ValueError):
        return 0


def _probe_while_loaded(
    url: str, path: str, headers: dict[str, str], count: int, progresses: list[Path]
) -> list[float]:
    """At least `count` probes, and on until every load has made progress during the probing.

    A 1000-step message, or the next episode's SUMO start, can outlast the first probes on a
    loaded machine; a load that never moves again fails the test rather than passing it idle.
    """
    before = [_progress(p) for p in progresses]
    latencies = _probe(url, path, headers, count)
    deadline = time.monotonic() + 60
    while not all(_progress(p) > b for p, b in zip(progresses, before, strict=True)):
        assert time.monotonic() < deadline, "a load stopped making progress"
        latencies += _probe(url, path, headers, 20)
    return latencies


def _stop(process: subprocess.Popen[bytes]) -> None:
    process.terminate()
    process.wait(30)


@pytest.mark.sumo
@pytest.mark.slow
def test_health_stays_fast_while_clients_stream(service, tmp_path) -> None:  # type: ignore[no-untyped-def]
    # One client at full speed (one step a message), one with the largest messages.
    loads = [_load(service, tmp_path, "ws", steps) for steps in (1, STEP_CAP)]
    try:
        wait_until(lambda: all(_progress(p) > 5 for _, p in loads), timeout=60, every=0.05)
        latencies = _probe_while_loaded(service.url, "/v1/health", {}, 200, [p for _, p in loads])
    finally:
        for process, _ in loads:
            _stop(process)
    print(f"health while streaming: {_figures(latencies)}")
    assert _p99_ms(latencies) < 100, sorted(latencies)[-5:]


@pytest.mark.sumo
@pytest.mark.slow
def test_fifty_rest_steps_on_one_session_do_not_hold_another_account(service, tmp_path) -> None:  # type: ignore[no-untyped-def]
    admin = service.client()
    bystander = {"Authorization": f"Bearer {admin.create_account('bystander').api_key}"}
    session = admin.create_session("ring_road")
    process, progress = _load(service, tmp_path, "rest", session.id)
    try:
        wait_until(lambda: _progress(progress) > 20, timeout=60, every=0.05)
        latencies = _probe_while_loaded(service.url, "/v1/me", bystander, 100, [progress])
        assert process.poll() is None  # every step answered 200 so far
    finally:
        _stop(process)
        admin.delete_session(session.id)
    print(f"/v1/me under 50 REST steppers: {_figures(latencies)}")
    assert max(latencies) < 0.5, sorted(latencies)[-5:]
