"""``SessionProcess.acall``: the worker's replies read on the event loop (asyncio and uvloop)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

import pytest
import uvloop

from service.errors import SimulationError
from service.sim.worker import SessionProcess

pytestmark = pytest.mark.sumo

RUNNERS: dict[str, Callable[[Any], Any]] = {"asyncio": asyncio.run, "uvloop": uvloop.run}


@pytest.mark.parametrize("loop", sorted(RUNNERS))
def test_acall_steps_reads_large_replies_and_survives_a_cancelled_caller(loop: str) -> None:
    with SessionProcess.start("leader_replay") as sp:

        async def scenario() -> None:
            first = await sp.acall("step", acceleration=0.5)
            assert first["step"] == 1
            # A caller that goes away mid-call must not shift the next caller's reply by one.
            pending = asyncio.ensure_future(sp.acall("step", steps=200))
            await asyncio.sleep(0)
            pending.cancel()
            with pytest.raises(asyncio.CancelledError):
                await pending
            after = await sp.acall("step")
            assert after["step"] == 202
            # Half a MB of recording: framed across many reads, unpickled off the loop.
            for _ in range(4):
                last = await sp.acall("step", steps=1000)  # SUMO drives: no collision
            assert not last["done"]
            columns = await sp.acall("recording")
            assert len(columns["t"]) == 4202
            with pytest.raises(SimulationError, match="use acall"):
                sp.call("observe")
            sp.detach()

        RUNNERS[loop](scenario())
        # Detached, the blocking call works again (the descriptor is blocking again).
        assert sp.call("observe")["step"] == 4202


def test_a_worker_that_dies_mid_call_is_an_error_not_a_hang() -> None:
    with SessionProcess.start("leader_replay") as sp:

        async def scenario() -> None:
            call = asyncio.ensure_future(sp.acall("step", steps=1000))
            await asyncio.sleep(0)
            sp._proc.kill()
            with pytest.raises(SimulationError, match="died"):
                await asyncio.wait_for(call, 30)

        uvloop.run(scenario())
        assert not sp.alive
