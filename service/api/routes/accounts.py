from __future__ import annotations

from fastapi import APIRouter
from sqlalchemy import text

from service import __version__
from service.api.deps import AccountDep, AdminDep, ServicesDep
from service.domain import accounts
from service.domain.schemas import (
    AccountCreate,
    AccountCreated,
    AccountPublic,
    ApiKeyCreated,
    WhoAmI,
)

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
