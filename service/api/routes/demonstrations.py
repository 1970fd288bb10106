from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, Query, Request, Response
from persona_client.models import (
    DemonstrationPublic,
    DemonstrationsPublic,
    DriverPublic,
    ImportedDriver,
    ImportResult,
)
from starlette.concurrency import run_in_threadpool

from service.api.body import read_limited
from service.api.deps import AccountDep, Limit, Offset, ServicesDep
from service.api.download import attachment
from service.domain import demo_format, demonstrations, drivers, personas
from service.domain.schemas import PersonaRecord

router = APIRouter(prefix="/v1", tags=["demonstrations"])

UPLOAD_CONTENT: dict[str, Any] = {
    "text/csv": {"schema": {"type": "string"}},
    "application/vnd.apache.parquet": {"schema": {"type": "string", "format": "binary"}},
    "application/json": {"schema": {"type": "array", "items": {"type": "object"}}},
}
UPLOAD_BODY = {"requestBody": {"required": True, "content": UPLOAD_CONTENT}}
IMPORT_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            **UPLOAD_CONTENT,
            "application/zip": {"schema": {"type": "string", "format": "binary"}},
        },
    }
}
Format = Literal["csv", "parquet", "json"]
# A zipped Minari dataset (service.domain.minari_format) imports, it does not upload.
ImportFormat = Literal["csv", "parquet", "json", "minari"]


ALREADY_STORED: dict[int | str, dict[str, Any]] = {
    200: {
        "model": DemonstrationPublic,
        "description": "The driver already had this content (same sha256): the existing "
        "demonstration, not a copy.",
    }
}


@router.post(
    "/drivers/{driver_id}/demonstrations",
    status_code=201,
    openapi_extra=UPLOAD_BODY,
    responses=ALREADY_STORED,
)
async def upload_demonstration(
    driver_id: str,
    request: Request,
    account: AccountDep,
    services: ServicesDep,
    response: Response,
    format: Format | None = Query(None, description="Default: from Content-Type, else csv."),
    name: str = Query("", max_length=200),
) -> DemonstrationPublic:
    """Upload one demonstration as the raw body (CSV, Parquet or JSON records). 201 with
    the new demonstration; 200 with the existing one if the driver already has this content."""
    settings = services.settings
    quota = demonstrations.Quota.from_settings(settings)

    def admit() -> None:
        # Ownership and a full account are refused before the body is read or parsed: any
        # key could otherwise make the server decode files for drivers it cannot see.
        with services.read() as db:
            drivers.get(db, account, driver_id)
            demonstrations.check_quota(db, account, quota)

    await run_in_threadpool(admit)
    data = await read_limited(request, settings.max_upload_bytes)
    fmt = format or demo_format.guess_format(None, request.headers.get("content-type"))

    def store() -> DemonstrationPublic:
        canonical = demonstrations.prepare_upload(
            data,
            fmt=fmt,
            max_rows=settings.max_demonstration_rows,
            max_json_bytes=settings.max_json_upload_bytes,
        )
        with services.tx() as db:
            demo, created = demonstrations.store_once(
                db,
                services.blobs,
                account,
                driver_id,
                canonical,
                source="upload",
                name=name,
                meta={"format": fmt},
                quota=quota,
            )
            if not created:
                response.status_code = 200
            return DemonstrationPublic.model_validate(demo)

    return await run_in_threadpool(store)


@router.post("/demonstrations/import", status_code=201, openapi_extra=IMPORT_BODY)
async def import_multi_driver(
    request: Request,
    account: AccountDep,
    services: ServicesDep,
    format: ImportFormat | None = Query(None, description="Default: from Content-Type."),
) -> ImportResult:
    """Import a multi-driver car-following file: one driver per ``driver_id``
    (reused by name), one demonstration per ``episode_id``; or, with ``format=minari``, a
    zipped Minari dataset (one demonstration per episode, its driver from the episode's
    ``driver_name``, else the dataset id). All or nothing. Episodes a driver already has
    (the same content) are listed, not copied: ``new`` counts the rest."""
    settings = services.settings

    def admit() -> None:
        with services.read() as db:
            demonstrations.check_quota(db, account, demonstrations.Quota.from_settings(settings))

    await run_in_threadpool(admit)
    data = await read_limited(request, settings.max_upload_bytes)
    fmt = format or demonstrations.import_format(request.headers.get("content-type"))

    def store() -> ImportResult:
        prepared = demonstrations.prepare_import(
            data,
            fmt=fmt,
            max_rows=settings.max_demonstration_rows,
            max_json_bytes=settings.max_json_upload_bytes,
        )
        imported = demonstrations.store_import(services, account, prepared, fmt=fmt)
        items = [
            ImportedDriver(
                driver=DriverPublic.model_validate(entry.driver),
                demonstrations=[
                    DemonstrationPublic.model_validate(d) for d in entry.demonstrations
                ],
            )
            for entry in imported
        ]
        return ImportResult(
            drivers=items,
            count=sum(len(i.demonstrations) for i in items),
            new=sum(entry.new for entry in imported),
        )

    return await run_in_threadpool(store)


@router.post("/drivers/{driver_id}/demonstrations/persona", status_code=201)
def record_persona(
    driver_id: str, body: PersonaRecord, account: AccountDep, services: ServicesDep
) -> DemonstrationPublic:
    """Record a synthetic persona: SUMO's own car-following model drives the ego."""
    return DemonstrationPublic.model_validate(personas.record(services, account, driver_id, body))


@router.get("/demonstrations")
def list_demonstrations(
    account: AccountDep,
    services: ServicesDep,
    driver_id: str | None = None,
    offset: Offset = 0,
    limit: Limit = 100,
) -> DemonstrationsPublic:
    with services.read() as db:
        rows, count = demonstrations.list_(
            db, account, driver_id=driver_id, offset=offset, limit=limit
        )
        return DemonstrationsPublic(
            data=[DemonstrationPublic.model_validate(r) for r in rows], count=count
        )


@router.get("/demonstrations/{demo_id}")
def get_demonstration(
    demo_id: str, account: AccountDep, services: ServicesDep
) -> DemonstrationPublic:
    with services.read() as db:
        return DemonstrationPublic.model_validate(demonstrations.get(db, account, demo_id))


# Bytes, not JSON: documented so, as schema checks compare the Content-Type.
DEMONSTRATION_FILE: dict[int | str, dict[str, Any]] = {
    200: {
        "content": {"application/vnd.apache.parquet": {}, "text/csv": {}, "application/zip": {}},
        "description": "The demonstration as Parquet (canonical bytes, X-Content-SHA256), "
        "CSV, or a zipped one-episode Minari dataset persona/<id>-v0 (minari).",
    }
}


@router.get(
    "/demonstrations/{demo_id}/download", response_class=Response, responses=DEMONSTRATION_FILE
)
def download_demonstration(
    demo_id: str,
    account: AccountDep,
    services: ServicesDep,
    format: Literal["parquet", "csv", "minari"] = "parquet",
) -> Response:
    with services.read() as db:
        demo = demonstrations.get(db, account, demo_id)
        driver = drivers.get(db, account, demo.driver_id)
    data, media_type = demonstrations.export(services.blobs, demo, format, driver_name=driver.name)
    suffix = "zip" if format == "minari" else format
    return attachment(data, media_type, f"{demo.id}.{suffix}", demo.sha256)


@router.delete("/demonstrations/{demo_id}", status_code=204)
def delete_demonstration(demo_id: str, account: AccountDep, services: ServicesDep) -> Response:
    with services.tx() as db:
        demonstrations.delete(db, services.blobs, account, demo_id)
    return Response(status_code=204)
