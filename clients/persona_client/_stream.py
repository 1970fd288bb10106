"""A session's WebSocket (sync): lock-step stepping, one step or a batch per message.

:class:`SessionStream` speaks the stream's two formats: ``json`` (text frames, the service's
default) and ``binary`` (observations as binary frames of JSON; errors stay text frames). The
binary format saves a text decode on each side and lets the service forward the SUMO worker's
bytes unchanged; :meth:`persona_client.Client.stream` asks for it unless told otherwise.

:class:`BlockingWebSocket` is the connection: the ``websockets`` library's sans-I/O protocol
driven on the calling thread over a blocking socket. (That library's own sync client reads in a
background thread and hands every message over to the caller's, one more thread wake-up per
step: about a third of the client's CPU time per lock-step step.)
"""

from __future__ import annotations

import json
import socket
import ssl
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any
from urllib.parse import urlencode

import orjson

from persona_client.errors import PersonaError, error_for

try:  # the ``stream`` extra; a plain install of the client imports without it
    from websockets.client import ClientProtocol
    from websockets.frames import Frame, Opcode
    from websockets.protocol import State
    from websockets.uri import parse_uri
except ImportError:  # pragma: no cover - exercised by the install-alone test
    ClientProtocol = None  # type: ignore[assignment,misc]

STREAM_FORMATS = ("binary", "json")
_READ_SIZE = 256 * 1024


def stream_path(session_id: str, format: str, fields: Sequence[str] | None) -> str:
    """The stream's path with the format and fields the client asks for."""
    if format not in STREAM_FORMATS:
        raise ValueError(f"format: one of {', '.join(STREAM_FORMATS)}, got {format!r}")
    query: dict[str, str] = {}
    if format != "json":
        query["format"] = format
    if fields is not None:
        query["fields"] = ",".join(fields)
    path = f"/v1/sessions/{session_id}/stream"
    return f"{path}?{urlencode(query)}" if query else path


class BlockingWebSocket:
    """A WebSocket client connection that reads and writes on the calling thread."""

    def __init__(
        self,
        url: str,
        headers: dict[str, str] | None = None,
        *,
        max_size: int = 2**24,
        open_timeout: float = 30.0,
    ) -> None:
        if ClientProtocol is None:
            raise PersonaError(
                "streaming a session needs websockets: pip install 'persona-client[stream]'"
            )
        uri = parse_uri(url)
        self._protocol = ClientProtocol(uri, max_size=max_size)
        sock = socket.create_connection((uri.host, uri.port), timeout=open_timeout)
        # Lock-step messages are small: send each at once rather than wait for more (Nagle).
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if uri.secure:
            sock = ssl.create_default_context().wrap_socket(sock, server_hostname=uri.host)
        self._sock = sock
        self._frames: deque[Frame] = deque()
        request = self._protocol.connect()
        for name, value in (headers or {}).items():
            request.headers[name] = value
        self._protocol.send_request(request)
        self._flush()
        while self._protocol.state is State.CONNECTING and self._protocol.handshake_exc is None:
            self._read()
        if self._protocol.handshake_exc is not None:
            self._sock.close()
            raise self._protocol.handshake_exc
        sock.settimeout(None)

    def _flush(self) -> None:
        for data in self._protocol.data_to_send():
            if data:
                self._sock.sendall(data)
            else:  # the protocol's signal to half-close after a close frame
                self._sock.shutdown(socket.SHUT_WR)

    def _read(self) -> None:
        data = self._sock.recv(_READ_SIZE)
        if data:
            self._protocol.receive_data(data)
        else:
            self._protocol.receive_eof()
        for event in self._protocol.events_received():
            if isinstance(event, Frame):  # the handshake's answer is read by the protocol
                self._frames.append(event)
        self._flush()  # pongs to the server's pings, the answer to a close

    def send(self, message: str | bytes) -> None:
        if isinstance(message, str):
            self._protocol.send_text(message.encode())
        else:
            self._protocol.send_binary(message)
        self._sock.sendall(b"".join(self._protocol.data_to_send()))

    def recv(self) -> str | bytes:
        """The next message (text as ``str``, binary as ``bytes``); raises
        ``websockets.exceptions.ConnectionClosed`` (with the close code) once closed."""
        parts: list[bytes] = []
        binary = False
        while True:
            while self._frames:
                frame = self._frames.popleft()
                if frame.opcode not in (Opcode.TEXT, Opcode.BINARY, Opcode.CONT):
                    continue  # pings are answered in _read, a close ends below
                if frame.opcode is not Opcode.CONT:
                    binary = frame.opcode is Opcode.BINARY
                parts.append(bytes(frame.data))
                if frame.fin:
                    data = b"".join(parts)
                    return data if binary else data.decode()
            if self._protocol.state is State.CLOSED:
                raise self._protocol.close_exc
            self._read()

    def close(self) -> None:
        try:
            if self._protocol.state is State.OPEN:
                self._protocol.send_close()
                self._flush()
        except OSError:
            pass
        finally:
            self._sock.close()

    def __enter__(self) -> BlockingWebSocket:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


class SessionStream:
    """Lock-step stepping over a session's WebSocket (either format)."""

    def __init__(self, send: Callable[[str], None], receive: Callable[[], str | bytes]) -> None:
        self._send = send
        self._receive = receive

    def step(self, **command: Any) -> dict[str, Any]:
        """One step message (``steps=n`` repeats the command); its observation."""
        self._send(orjson.dumps(command).decode())
        return self._answer()

    def steps(self, commands: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
        """Several step commands in one message (at most 1000 steps in all); the observation
        after each. For commands that do not depend on the observations in between."""
        self._send(orjson.dumps({"batch": list(commands)}).decode())
        return self._answer()

    def _answer(self) -> Any:
        message = self._receive()
        if isinstance(message, bytes):  # binary format: only observations come as bytes
            return orjson.loads(message)
        answer = orjson.loads(message)
        if isinstance(answer, dict) and "error" in answer and "t" not in answer:
            raise error_for(422, answer)
        return answer

    def send(self, message: dict[str, Any]) -> None:
        self._send(json.dumps(message))

    def receive(self) -> dict[str, Any]:
        return json.loads(self._receive())
