"""Helpers every suite uses: free ports, waiting, and whether a process is gone."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

from service.bench.local_service import free_port

__all__ = ["AppTransport", "free_port", "pid_alive", "process_tree", "wait_gone", "wait_until"]


class AppTransport(httpx.BaseTransport):
    """The typed client's (httpx) requests into the app in-process, through its TestClient.

    Starlette's TestClient is built on ``httpx2`` where that is installed (and on httpx
    otherwise): its own transport cannot serve an ``httpx.Client``, so each request is
    handed over as method, URL, headers and body, and the answer handed back the same way.
    """

    # Describe the bytes as sent; the body is handed back decoded and whole.
    _DROPPED = frozenset({"content-encoding", "content-length", "transfer-encoding"})

    def __init__(self, app_client: Any) -> None:
        self.app_client = app_client

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        answer = self.app_client.request(
            request.method,
            str(request.url),
            headers=list(request.headers.multi_items()),
            content=request.read(),
        )
        kept = self._DROPPED
        headers = [(k, v) for k, v in answer.headers.multi_items() if k.lower() not in kept]
        return httpx.Response(
            answer.status_code, headers=headers, content=answer.content, request=request
        )


def wait_until(predicate: Callable[[], Any], timeout: float, *, every: float = 0.2) -> Any:
    """The first truthy value of ``predicate()``; TimeoutError after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise TimeoutError(f"condition not met within {timeout} s")
        time.sleep(every)


def pid_alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie (exited, not yet reaped)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def wait_gone(pid: int, timeout: float = 10.0) -> bool:
    try:
        wait_until(lambda: not pid_alive(pid), timeout, every=0.1)
    except TimeoutError:
        return False
    return True


def process_tree(pid: int) -> set[int]:
    """``pid`` and its descendants (Linux /proc), including those in other sessions."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(entry.name))
    found: set[int] = set()
    todo = [pid]
    while todo:
        current = todo.pop()
        if current in found:
            continue
        found.add(current)
        todo.extend(children.get(current, []))
    return found
