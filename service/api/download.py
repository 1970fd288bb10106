"""File downloads: one response shape for every route that hands out a file."""

from __future__ import annotations

from fastapi import Response


def attachment(data: bytes, media_type: str, filename: str, sha256: str | None = None) -> Response:
    """``data`` as a download named ``filename`` (server-made names only: ids and suffixes,
    never a user's text), with its content hash where the service stores one."""
    headers = {"Content-Disposition": f'attachment; filename="{filename}"'}
    if sha256 is not None:
        headers["X-Content-SHA256"] = sha256
    return Response(data, media_type=media_type, headers=headers)
