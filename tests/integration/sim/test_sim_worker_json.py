"""The worker's JSON replies: the same observations as the pickled ones, batches, fields."""

from __future__ import annotations

import asyncio

import orjson
import pytest

from service.errors import SimulationError
from service.sim.encoding import OBSERVATION_FIELDS, check_fields
from service.sim.worker import SessionProcess

pytestmark = pytest.mark.sumo


def test_json_replies_equal_pickled_ones_and_batches_equal_single_steps() -> None:
    commands = [{"acceleration": 0.5}, {"throttle": 0.3, "steps": 2}, {}, {"brake": 0.2}]
    with (
        SessionProcess.start("ring_road", seed=3) as pickled,
        SessionProcess.start("ring_road", seed=3) as encoded,
        SessionProcess.start("ring_road", seed=3) as batched,
    ):
        first = pickled.observe()
        assert tuple(first) == OBSERVATION_FIELDS  # the keys the wire module names
        assert orjson.loads(encoded.call_json("observe")) == first
        singles = [pickled.step(**c) for c in commands]
        assert [orjson.loads(encoded.call_json("step", **c)) for c in commands] == singles
        assert batched.steps(commands) == singles
        few = orjson.loads(batched.call_json("steps", check_fields(["speed"]), commands=[{}]))
        assert few == [{"speed": pickled.step()["speed"], "done": False}]
        with pytest.raises(SimulationError, match="lane_change"):
            encoded.call_json("step", lane_change=5)


def test_acall_json_on_the_event_loop() -> None:
    with SessionProcess.start("leader_replay") as sp:

        async def scenario() -> list[bytes]:
            replies = [await sp.acall_json("step", acceleration=0.5) for _ in range(3)]
            sp.detach()
            return replies

        replies = asyncio.run(scenario())
        assert [orjson.loads(r)["step"] for r in replies] == [1, 2, 3]
        assert sp.call("observe")["step"] == 3
