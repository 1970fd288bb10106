"""The typed client's session stream: paths, both formats, batches, errors (no service)."""

from __future__ import annotations

import orjson
import pytest
from persona_client import SessionStream
from persona_client._stream import stream_path
from persona_client.errors import APIError, PersonaError

OBSERVATION = {"t": 0.1, "speed": 3.0, "done": False}


def test_stream_path_asks_for_the_format_and_fields() -> None:
    assert stream_path("ses_1", "json", None) == "/v1/sessions/ses_1/stream"
    assert stream_path("ses_1", "binary", None) == "/v1/sessions/ses_1/stream?format=binary"
    assert (
        stream_path("ses_1", "binary", ["speed", "gap"])
        == "/v1/sessions/ses_1/stream?format=binary&fields=speed%2Cgap"
    )
    with pytest.raises(ValueError, match="format"):
        stream_path("ses_1", "xml", None)


class FakeSocket:
    def __init__(self, *answers: str | bytes) -> None:
        self.sent: list[str] = []
        self.answers = list(answers)

    def send(self, message: str) -> None:
        self.sent.append(message)

    def receive(self) -> str | bytes:
        return self.answers.pop(0)


def test_observations_come_as_binary_or_text_frames_and_the_same_dict() -> None:
    frames = FakeSocket(orjson.dumps(OBSERVATION), orjson.dumps(OBSERVATION).decode())
    stream = SessionStream(frames.send, frames.receive)
    assert stream.step(acceleration=0.5) == OBSERVATION
    assert stream.step(acceleration=0.5) == OBSERVATION
    assert [orjson.loads(m) for m in frames.sent] == [{"acceleration": 0.5}] * 2


def test_a_batch_is_one_message_and_one_observation_per_command() -> None:
    frames = FakeSocket(orjson.dumps([OBSERVATION, OBSERVATION]))
    stream = SessionStream(frames.send, frames.receive)
    commands = [{"acceleration": 1.0}, {"brake": 0.5}]
    assert stream.steps(commands) == [OBSERVATION, OBSERVATION]
    assert orjson.loads(frames.sent[0]) == {"batch": commands}


def test_an_error_text_frame_raises() -> None:
    error = {"error": "too_many_requests", "detail": "slow down"}
    frames = FakeSocket(orjson.dumps(error).decode())
    with pytest.raises((APIError, PersonaError), match="slow down"):
        SessionStream(frames.send, frames.receive).step(acceleration=0.0)
