"""The frames and requests on the pipe between the API process and a SUMO worker."""

from __future__ import annotations

import asyncio
import multiprocessing as mp
import os
import socket
import struct

import pytest

from service.sim.pipe import (
    JSON,
    PICKLED,
    AsyncFrames,
    BlockingFrames,
    FrameCutter,
    decode_request,
    encode_request,
    frame,
    write_frame,
)


def test_a_json_request_round_trips_without_pickle() -> None:
    payload = encode_request(
        "step", {"acceleration": -1.25, "steps": 3}, ("speed", "done"), as_json=True
    )
    assert payload[:1] == JSON
    assert b"acceleration" in payload  # readable JSON, not a pickle
    assert decode_request(payload) == (
        "step",
        {"acceleration": -1.25, "steps": 3},
        ("speed", "done"),
        True,
    )
    all_fields = encode_request("observe", {}, None, as_json=True)
    assert decode_request(all_fields) == ("observe", {}, None, True)


def test_other_calls_are_pickled_so_they_may_carry_python_objects() -> None:
    payload = encode_request("step_controlled", {"act_fn": len, "steps": 2}, None, as_json=False)
    assert payload[:1] == PICKLED
    method, kwargs, fields, as_json = decode_request(payload)
    assert (method, kwargs["act_fn"], kwargs["steps"], fields, as_json) == (
        "step_controlled",
        len,
        2,
        None,
        False,
    )


def test_frames_are_those_of_multiprocessing_connection() -> None:
    ours, theirs = mp.Pipe(duplex=True)
    try:
        theirs.send_bytes(b"hello")
        raw = os.read(ours.fileno(), 100)
        assert raw == frame(b"hello") == struct.pack("!i", 5) + b"hello"
        write_frame(ours.fileno(), b"x" * 70_000)  # more than one write's worth for a pipe
        assert theirs.recv_bytes() == b"x" * 70_000
    finally:
        ours.close()
        theirs.close()


def test_the_cutter_waits_for_whole_frames_and_reads_the_long_header() -> None:
    cutter = FrameCutter()
    stream = frame(b"one") + frame(b"") + struct.pack("!iQ", -1, 4) + b"four"
    for byte in stream:
        cutter.feed(bytes([byte]))
    assert list(cutter.frames) == [b"one", b"", b"four"]
    assert not cutter.buf


def test_blocking_frames_read_one_frame_at_a_time_then_eof() -> None:
    left, right = socket.socketpair()
    try:
        left.sendall(frame(b"a") + frame(b"bc"))
        frames = BlockingFrames(right.fileno())
        assert frames.next() == b"a"
        assert frames.next() == b"bc"
        left.close()
        with pytest.raises(EOFError):
            frames.next()
    finally:
        right.close()


def test_async_frames_await_replies_on_the_loop_and_see_the_worker_go() -> None:
    left, right = socket.socketpair()

    async def exchange() -> tuple[bytes, bytes]:
        frames = AsyncFrames(right.fileno(), asyncio.get_running_loop())
        frames.write(b"request")
        assert BlockingFrames(left.fileno()).next() == b"request"
        asyncio.get_running_loop().call_soon(left.sendall, frame(b"reply"))
        first = await frames.next()
        left.sendall(frame(b"x" * 100_000))  # larger than one read
        second = await frames.next()
        left.close()
        with pytest.raises(EOFError):
            await frames.next()
        assert not frames.attached  # EOF stops the watching
        return first, second

    try:
        first, second = asyncio.run(exchange())
        assert (first, second) == (b"reply", b"x" * 100_000)
        assert os.get_blocking(right.fileno())  # given back blocking once detached
    finally:
        right.close()
