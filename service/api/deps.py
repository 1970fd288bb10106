"""Dependencies as ``Annotated`` aliases, so routes read as plain signatures."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request, WebSocket
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from service.domain import accounts
from service.errors import NotFound
from service.state import Services
from service.storage.models import Account

bearer = HTTPBearer(auto_error=False, description="API key: `Authorization: Bearer <key>`")


def get_services(request: Request) -> Services:
    return request.app.state.services  # type: ignore[no-any-return]


ServicesDep = Annotated[Services, Depends(get_services)]


def get_account(
    services: ServicesDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> Account:
    key = credentials.credentials if credentials else None
    with services.read() as db:
        return accounts.authenticate(db, key)


AccountDep = Annotated[Account, Depends(get_account)]


def get_admin(account: AccountDep) -> Account:
    if not account.is_admin:
        # Not 403: a non-admin should not learn that admin routes exist.
        raise NotFound("not found")
    return account


AdminDep = Annotated[Account, Depends(get_admin)]


def websocket_account(websocket: WebSocket) -> Account:
    """Browsers cannot set headers on a WebSocket, so ``?key=`` is accepted too."""
    services: Services = websocket.app.state.services
    header = websocket.headers.get("authorization", "")
    key = header[7:] if header.lower().startswith("bearer ") else websocket.query_params.get("key")
    with services.read() as db:
        return accounts.authenticate(db, key)
