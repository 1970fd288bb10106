"""The WebSocket's fast path through ``persona serve`` on loopback, real SUMO: the binary
format, batches and field selection give the observations of the default JSON format."""

from __future__ import annotations

from typing import Any

import orjson
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

pytestmark = [pytest.mark.sumo, pytest.mark.slow]

SEED = 7
COMMANDS = [
    {"acceleration": 1.0},
    {"throttle": 0.4},
    {"brake": 0.3},
    {"acceleration": -0.5, "steps": 3},
    {},  # SUMO drives this one
    {"acceleration": 0.2, "lane_change": 1},
] * 5


def test_binary_batches_and_fields_match_the_json_format(service) -> None:  # type: ignore[no-untyped-def]
    client = service.client()
    driven = {}
    for how in ("json", "binary", "batch"):
        session = client.create_session("highway_straight", seed=SEED)
        if how == "batch":
            with client.stream(session.id) as stream:
                half = len(COMMANDS) // 2
                driven[how] = stream.steps(COMMANDS[:half]) + stream.steps(COMMANDS[half:])
        else:
            with client.stream(session.id, format=how) as stream:
                driven[how] = [stream.step(**command) for command in COMMANDS]
        assert client.get_session(session.id).observation == driven[how][-1]
        client.delete_session(session.id)
    assert driven["json"][-1]["step"] == sum(c.get("steps", 1) for c in COMMANDS)
    assert driven["binary"] == driven["json"]
    assert driven["batch"] == driven["json"]

    session = client.create_session("highway_straight", seed=SEED)
    with client.stream(session.id, fields=["speed", "gap"]) as stream:
        few = [stream.step(**command) for command in COMMANDS[:4]]
    assert few == [{k: o[k] for k in ("speed", "gap", "done")} for o in driven["json"][:4]]
    client.delete_session(session.id)


def test_binary_frames_carry_observations_and_text_frames_errors(service) -> None:  # type: ignore[no-untyped-def]
    client = service.client()
    session = client.create_session("highway_straight", seed=SEED)
    url = service.url.replace("http://", "ws://") + f"/v1/sessions/{session.id}/stream"
    headers = {"Authorization": f"Bearer {service.admin_key}"}
    with connect(url + "?format=binary", additional_headers=headers) as ws:
        ws.send(orjson.dumps({"acceleration": 1.0, "brake": 1.0}).decode())
        error = ws.recv()
        assert isinstance(error, str) and orjson.loads(error)["error"] == "invalid_input"
        ws.send(orjson.dumps({"batch": [{"steps": 600}, {"steps": 401}]}).decode())
        too_many = orjson.loads(ws.recv())
        assert too_many["error"] == "invalid_input" and "1000" in too_many["detail"]
        ws.send(orjson.dumps({"acceleration": 0.5}).decode())
        observation = ws.recv()
        assert isinstance(observation, bytes) and orjson.loads(observation)["step"] == 1
    for options in ("?format=xml", "?fields=speed,nope"):
        with (
            connect(url + options, additional_headers=headers) as ws,
            pytest.raises(ConnectionClosed) as closed,
        ):
            ws.recv()
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 4400
    client.delete_session(session.id)


def test_the_stream_gives_the_observations_of_the_simulation_for_the_same_seed(
    service: Any,
) -> None:
    """The worker's JSON requests and the stream change no value: every observation over the
    WebSocket and over REST is the one the same seed's Simulation returns as Python objects
    (the worker's pickled reply), as JSON encodes it."""
    from service.sim.worker import SessionProcess

    with SessionProcess.start("highway_straight", seed=SEED) as direct:
        expected = [orjson.loads(orjson.dumps(direct.step(**c))) for c in COMMANDS]
    client = service.client()
    session = client.create_session("highway_straight", seed=SEED)
    with client.stream(session.id) as stream:
        streamed = [stream.step(**command) for command in COMMANDS]
    client.delete_session(session.id)
    session = client.create_session("highway_straight", seed=SEED)
    rest = [client.step(session.id, **command) for command in COMMANDS]
    client.delete_session(session.id)
    assert streamed == expected
    assert rest == expected
