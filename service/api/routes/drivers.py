from __future__ import annotations

from fastapi import APIRouter, Response
from persona_client.models import DriverCreate, DriverPublic, DriversPublic

from service.api.deps import AccountDep, Limit, Offset, ServicesDep
from service.domain import drivers

router = APIRouter(prefix="/v1/drivers", tags=["drivers"])


@router.post("", status_code=201)
def create_driver(body: DriverCreate, account: AccountDep, services: ServicesDep) -> DriverPublic:
    with services.tx() as db:
        return DriverPublic.model_validate(drivers.create(db, account, body.name, body.description))


@router.get("")
def list_drivers(
    account: AccountDep,
    services: ServicesDep,
    offset: Offset = 0,
    limit: Limit = 100,
) -> DriversPublic:
    with services.read() as db:
        rows, count = drivers.list_(db, account, offset=offset, limit=limit)
        return DriversPublic(data=[DriverPublic.model_validate(r) for r in rows], count=count)


@router.get("/{driver_id}")
def get_driver(driver_id: str, account: AccountDep, services: ServicesDep) -> DriverPublic:
    with services.read() as db:
        return DriverPublic.model_validate(drivers.get(db, account, driver_id))


@router.delete("/{driver_id}", status_code=204)
def delete_driver(driver_id: str, account: AccountDep, services: ServicesDep) -> Response:
    """Delete the driver with its demonstrations, controllers and finished jobs (and their
    artifacts); its queued and running jobs are cancelled."""
    with services.tx() as db:
        cancelled = drivers.delete(db, services.blobs, account, driver_id)
    if cancelled and services.executor is not None:
        services.executor.wake()  # running ones are ended now, not at the next poll
    return Response(status_code=204)
