"""Observations on the wire: field selection and the JSON the worker sends (no SUMO)."""

from __future__ import annotations

import math

import orjson
import pytest

from service.domain.sessions import StreamFormat
from service.errors import InvalidInput
from service.sim.encoding import OBSERVATION_FIELDS, check_fields, encode_json

OBSERVATION = {k: float(i) for i, k in enumerate(OBSERVATION_FIELDS)} | {
    "done": False,
    "leader_id": "cars.1",
    "nearby": [{"id": "cars.1", "x": 1.0, "y": 2.0, "speed": 3.0, "lane_index": 0}],
}


def test_fields_are_validated_deduplicated_and_always_say_done() -> None:
    assert check_fields(None) is None
    assert check_fields(["speed", "gap", "speed", ""]) == ("speed", "gap", "done")
    assert check_fields(["done", "t"]) == ("done", "t")
    with pytest.raises(InvalidInput, match="'spede'") as bad:
        check_fields(["speed", "spede"])
    assert "known: t, step, speed" in bad.value.message


def test_encode_json_keeps_the_observation_or_only_the_asked_fields() -> None:
    assert orjson.loads(encode_json(OBSERVATION)) == OBSERVATION
    few = orjson.loads(encode_json(OBSERVATION, ("speed", "done")))
    assert few == {"speed": OBSERVATION["speed"], "done": False}
    batch = orjson.loads(encode_json([OBSERVATION, OBSERVATION], ("gap", "done")))
    assert batch == [{"gap": OBSERVATION["gap"], "done": False}] * 2


def test_encode_json_is_the_json_the_api_always_sent() -> None:
    # orjson, as the route used: a NaN becomes null, floats round-trip exactly.
    observation = OBSERVATION | {"accel": math.nan, "speed": 0.1 + 0.2}
    decoded = orjson.loads(encode_json(observation))
    assert decoded["accel"] is None and decoded["speed"] == 0.1 + 0.2


def test_stream_format_parses_the_query_and_refuses_unknown_options() -> None:
    assert StreamFormat.parse(None, None) == StreamFormat(binary=False, fields=None)
    assert StreamFormat.parse("binary", "speed,gap") == StreamFormat(
        binary=True, fields=("speed", "gap", "done")
    )
    with pytest.raises(InvalidInput, match="format"):
        StreamFormat.parse("msgpack", None)
    with pytest.raises(InvalidInput, match="fields"):
        StreamFormat.parse("json", "speed,nope")
