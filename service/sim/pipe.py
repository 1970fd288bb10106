"""Frames on the pipe between the API process and a SUMO worker, and what a request says.

A frame is framed as ``multiprocessing.Connection`` frames its messages (a 4-byte big-endian
length, or -1 and an 8-byte length, then the payload), so start-up and shutdown can use the
``Connection`` as it is, while the per-step path reads and writes the descriptor directly:
one ``read`` per message instead of two, no ``Connection`` layers, and no pickle.

Requests start with a tag byte:

- ``J``: a call whose answer the API forwards as JSON (``step``, ``steps``, ``observe``): the
  JSON array ``[method, kwargs, fields]`` (``fields`` null for all of them). Step commands are
  a few numbers, so JSON costs less than a pickle both ways and keeps code out of the request;
- ``P``: any other call: the pickle of ``(method, kwargs, None)`` (its arguments may be
  Python objects, e.g. the policy of ``step_controlled``).

Replies keep their tags (``J`` + JSON text, ``P`` + pickle), see :mod:`service.sim.worker`.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import pickle
import struct
from collections import deque
from typing import Any

import orjson

__all__ = [
    "JSON",
    "PICKLED",
    "AsyncFrames",
    "BlockingFrames",
    "FrameCutter",
    "decode_request",
    "encode_request",
    "frame",
    "write_frame",
]

JSON, PICKLED = b"J", b"P"
_SHORT = struct.Struct("!i")
_LONG = struct.Struct("!Q")
_CHUNK = 64 * 1024  # below malloc's mmap threshold: a read allocates this much


def encode_request(method: str, kwargs: dict[str, Any], fields: Any, *, as_json: bool) -> bytes:
    """A request's payload: JSON for an observation call answered as JSON, else a pickle."""
    if as_json:
        return JSON + orjson.dumps([method, kwargs, fields])
    return PICKLED + pickle.dumps((method, kwargs, None), pickle.HIGHEST_PROTOCOL)


def decode_request(payload: bytes) -> tuple[str, dict[str, Any], tuple[str, ...] | None, bool]:
    """``(method, kwargs, fields, as_json)`` of a request payload (see the module's doc)."""
    if payload[:1] == JSON:
        method, kwargs, fields = orjson.loads(payload[1:])
        return method, kwargs, tuple(fields) if fields is not None else None, True
    method, kwargs, _ = pickle.loads(payload[1:])
    return method, kwargs, None, False


def frame(payload: bytes) -> bytes:
    """``payload`` with its length in front, as ``Connection.send_bytes`` writes it."""
    size = len(payload)
    if size > 0x7FFFFFFF:
        return _SHORT.pack(-1) + _LONG.pack(size) + payload
    return _SHORT.pack(size) + payload


def write_frame(fd: int, payload: bytes) -> None:
    """Write one frame to a blocking descriptor (one ``write`` unless the pipe is full)."""
    data = memoryview(frame(payload))
    while data:
        data = data[os.write(fd, data) :]


class FrameCutter:
    """Bytes as they arrive, cut into frames."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.frames: deque[bytes] = deque()

    def feed(self, chunk: bytes) -> None:
        buf = self.buf
        buf += chunk
        while len(buf) >= 4:
            (size,) = _SHORT.unpack_from(buf)
            head = 4
            if size == -1:
                if len(buf) < 12:
                    return
                (size,) = _LONG.unpack_from(buf, 4)
                head = 12
            if len(buf) < head + size:
                return
            self.frames.append(bytes(buf[head : head + size]))
            del buf[: head + size]


class BlockingFrames:
    """The frames of a blocking descriptor, one ``read`` per frame when it arrives whole."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.cutter = FrameCutter()

    def next(self) -> bytes:
        """The next frame; ``EOFError`` once the other end has closed."""
        frames = self.cutter.frames
        while not frames:
            chunk = os.read(self.fd, _CHUNK)
            if not chunk:
                raise EOFError("the pipe's other end is closed")
            self.cutter.feed(chunk)
        return frames.popleft()


class AsyncFrames:
    """The frames of a descriptor, read on an event loop as they arrive.

    Blocking reads cannot be used once the loop watches the descriptor (uvloop makes it
    non-blocking). The reader stays registered for the handle's life on this loop: no
    registration cost per message.
    """

    def __init__(self, fd: int, loop: asyncio.AbstractEventLoop) -> None:
        self.fd = fd
        self.loop = loop
        self.cutter = FrameCutter()
        self.waiter: asyncio.Future[None] | None = None
        self.eof = False
        self.attached = True
        os.set_blocking(fd, False)
        loop.add_reader(fd, self._readable)

    def _readable(self) -> None:
        try:
            while True:
                chunk = os.read(self.fd, _CHUNK)
                if not chunk:
                    self._end()
                    break
                self.cutter.feed(chunk)
                if len(chunk) < _CHUNK:
                    break
        except BlockingIOError:
            pass
        except OSError:
            self._end()
        waiter = self.waiter
        if waiter is not None and not waiter.done() and (self.cutter.frames or self.eof):
            waiter.set_result(None)

    def _end(self) -> None:
        # EOF (the worker died): stop watching, or the loop would spin on a readable EOF.
        self.eof = True
        self.detach()

    async def next(self) -> bytes:
        frames = self.cutter.frames
        while not frames:
            if self.eof:
                raise EOFError("the SUMO worker closed its pipe")
            self.waiter = self.loop.create_future()
            try:
                await self.waiter
            finally:
                self.waiter = None
        return frames.popleft()

    def write(self, payload: bytes) -> None:
        """Send one request. It must be small (a step message is at most a few kB): the
        descriptor is non-blocking, and in a strict request/reply exchange the pipe is empty
        when a request goes out, so it is written at once."""
        data = memoryview(frame(payload))
        while data:
            data = data[os.write(self.fd, data) :]

    def detach(self) -> None:
        """Stop watching (on the loop's thread) and give the descriptor back its blocking mode."""
        if not self.attached:
            return
        self.attached = False
        with contextlib.suppress(Exception):  # the loop may be closed already
            self.loop.remove_reader(self.fd)
        with contextlib.suppress(OSError):
            os.set_blocking(self.fd, True)
