"""Dependencies as ``Annotated`` aliases, so routes read as plain signatures."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header, Query, Request, WebSocket
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.concurrency import run_in_threadpool

from service.errors import NotFound
from service.state import Services
from service.storage.models import Account

bearer = HTTPBearer(auto_error=False, description="API key: `Authorization: Bearer <key>`")


async def get_services(request: Request) -> Services:
    # async: FastAPI runs a plain function dependency in the thread pool, a hand-off per request.
    return request.app.state.services


ServicesDep = Annotated[Services, Depends(get_services)]


async def get_account(
    services: ServicesDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> Account:
    # On the event loop: a remembered key costs no thread hand-off (most of a REST step's
    # time in the API was the lookup); a lookup in the database goes to the thread pool.
    key = credentials.credentials if credentials else None
    account = services.keys.cached(key)
    if account is None:
        account = await run_in_threadpool(services.keys.authenticate, services.read, key)
    return account


AccountDep = Annotated[Account, Depends(get_account)]


def get_admin(account: AccountDep) -> Account:
    if not account.is_admin:
        # Not 403: a non-admin should not learn that admin routes exist.
        raise NotFound("not found")
    return account


AdminDep = Annotated[Account, Depends(get_admin)]


# Bounded integers for every list route and every event cursor. Unbounded ones reached the
# database driver, which raises OverflowError (a 500) past 2**63; these bounds answer 422 first.
MAX_OFFSET = 10**9
MAX_LIMIT = 1000
# Event ids are the job_events table's INTEGER key: 32 bits on PostgreSQL (a larger value in
# the query is an "integer out of range" error there), so nothing larger can exist.
MAX_EVENT_ID = 2**31 - 1

Offset = Annotated[int, Query(ge=0, le=MAX_OFFSET, description=f"Rows to skip (0..{MAX_OFFSET}).")]
Limit = Annotated[int, Query(ge=1, le=MAX_LIMIT, description=f"Rows to return (1..{MAX_LIMIT}).")]
AfterEventId = Annotated[
    int, Query(ge=0, le=MAX_EVENT_ID, description="Only events with a larger id.")
]
# A Last-Event-ID that is not a decimal integer in range is refused (422), not ignored: the
# service only ever sends such ids, so anything else is a client bug worth reporting.
LastEventId = Annotated[
    int | None,
    Header(
        alias="Last-Event-ID",
        ge=0,
        le=MAX_EVENT_ID,
        description="SSE resume point: the id of the last event received (as `after`).",
    ),
]


def websocket_account(websocket: WebSocket) -> Account:
    """Browsers cannot set headers on a WebSocket, so ``?key=`` is accepted too."""
    services: Services = websocket.app.state.services
    header = websocket.headers.get("authorization", "")
    key = header[7:] if header.lower().startswith("bearer ") else websocket.query_params.get("key")
    return services.keys.authenticate(services.read, key)
