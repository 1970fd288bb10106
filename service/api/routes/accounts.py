from __future__ import annotations

from collections.abc import Sequence

from fastapi import APIRouter, Response
from persona_client.models import (
    AccountCreate,
    AccountCreated,
    AccountPublic,
    ApiKeyCreated,
    ApiKeyPublic,
    ApiKeysPublic,
    WhoAmI,
)
from sqlalchemy import text

from service import __version__
from service.api.deps import AccountDep, AdminDep, ServicesDep
from service.domain import accounts
from service.storage.models import ApiKey

router = APIRouter(prefix="/v1")


@router.get("/health", tags=["meta"])
def health(services: ServicesDep) -> dict[str, object]:
    """Liveness and readiness; needs no key."""
    with services.read() as db:
        db.execute(text("SELECT 1"))
    executor = services.executor
    return {
        "status": "ok",
        "version": __version__,
        "executor": services.settings.executor,
        "workers": getattr(executor, "workers", 0) if executor else 0,
        "sessions": len(services.sessions._sessions),
    }


@router.get("/me", tags=["accounts"])
def whoami(account: AccountDep) -> WhoAmI:
    return WhoAmI(account=AccountPublic.model_validate(account))


@router.post("/accounts", status_code=201, tags=["accounts"])
def create_account(body: AccountCreate, _: AdminDep, services: ServicesDep) -> AccountCreated:
    with services.tx() as db:
        account, key = accounts.create_account(db, body.name)
        return AccountCreated(account=AccountPublic.model_validate(account), api_key=key)


@router.get("/accounts", tags=["accounts"])
def list_accounts(_: AdminDep, services: ServicesDep) -> list[AccountPublic]:
    with services.read() as db:
        return [AccountPublic.model_validate(a) for a in accounts.list_accounts(db)]


@router.post("/accounts/{account_id}/keys", status_code=201, tags=["accounts"])
def create_key(account_id: str, _: AdminDep, services: ServicesDep) -> ApiKeyCreated:
    with services.tx() as db:
        row, key = accounts.create_key(db, account_id)
        return ApiKeyCreated(id=row.id, account_id=row.account_id, api_key=key)


@router.get("/accounts/{account_id}/keys", tags=["accounts"])
def list_account_keys(account_id: str, _: AdminDep, services: ServicesDep) -> ApiKeysPublic:
    """An account's keys, working and revoked (admin)."""
    with services.read() as db:
        return _keys(accounts.list_keys(db, account_id))


@router.get("/me/keys", tags=["accounts"])
def list_my_keys(account: AccountDep, services: ServicesDep) -> ApiKeysPublic:
    """Your keys, working and revoked."""
    with services.read() as db:
        return _keys(accounts.list_keys(db, account.id))


@router.post("/me/keys", status_code=201, tags=["accounts"])
def create_my_key(account: AccountDep, services: ServicesDep) -> ApiKeyCreated:
    """A new key for your account, shown once. To rotate: create one, use it, revoke the old."""
    with services.tx() as db:
        row, key = accounts.create_key(db, account.id)
        return ApiKeyCreated(id=row.id, account_id=row.account_id, api_key=key)


@router.delete("/keys/{key_id}", status_code=204, tags=["accounts"])
def revoke_key(key_id: str, account: AccountDep, services: ServicesDep) -> Response:
    """Revoke one of your keys (the admin: any key); it answers 401 from the next request."""
    with services.tx() as db:
        row = accounts.revoke_key(db, account, key_id, env_admin_key=services.settings.admin_key)
    services.keys.forget(row.key_hash)  # after the commit: nothing can cache it again
    return Response(status_code=204)


def _keys(rows: Sequence[ApiKey]) -> ApiKeysPublic:
    return ApiKeysPublic(data=[ApiKeyPublic.model_validate(r) for r in rows], count=len(rows))
