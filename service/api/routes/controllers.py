from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Query, Response
from persona_client.models import (
    ArtifactPublic,
    ArtifactsPublic,
    ControllerPublic,
    ControllersPublic,
)

from service.api.deps import AccountDep, Limit, Offset, ServicesDep
from service.api.download import attachment
from service.domain import controllers
from service.storage.models import Artifact, Controller

router = APIRouter(prefix="/v1", tags=["controllers"])


def _public(db, controller: Controller) -> ControllerPublic:
    data = {c: getattr(controller, c) for c in ControllerPublic.model_fields if c != "current"}
    return ControllerPublic(**data, current=controllers.is_current(db, controller))


def _artifact(artifact: Artifact) -> ArtifactPublic:
    data = {c: getattr(artifact, c) for c in ArtifactPublic.model_fields if c != "download"}
    return ArtifactPublic(**data, download=f"/v1/artifacts/{artifact.id}/download")


@router.get("/controllers")
def list_controllers(
    account: AccountDep,
    services: ServicesDep,
    driver_id: str | None = Query(None, max_length=100),
    offset: Offset = 0,
    limit: Limit = 100,
) -> ControllersPublic:
    with services.read() as db:
        rows, count = controllers.list_(
            db, account, driver_id=driver_id, offset=offset, limit=limit
        )
        return ControllersPublic(data=[_public(db, r) for r in rows], count=count)


@router.get("/controllers/{controller_id}")
def get_controller(
    controller_id: str, account: AccountDep, services: ServicesDep
) -> ControllerPublic:
    with services.read() as db:
        return _public(db, controllers.get(db, account, controller_id))


# Downloads are bytes, not JSON: documented so, as schema checks compare the Content-Type.
CONTROLLER_FILE: dict[int | str, dict[str, Any]] = {
    200: {"content": {"application/octet-stream": {}}, "description": "The .npz"}
}
ARTIFACT_FILE: dict[int | str, dict[str, Any]] = {
    200: {"content": {"*/*": {}}, "description": "The file, as its media_type."}
}


@router.get(
    "/controllers/{controller_id}/download", response_class=Response, responses=CONTROLLER_FILE
)
def download_controller(controller_id: str, account: AccountDep, services: ServicesDep) -> Response:
    """The artifact: an ``.npz`` holding a JSON header and arrays (no pickle)."""
    with services.read() as db:
        controller = controllers.get(db, account, controller_id)
    data = controllers.load_bytes(services.blobs, controller)
    return attachment(data, "application/octet-stream", f"{controller.id}.npz", controller.sha256)


@router.post("/controllers/{controller_id}/activate")
def activate_controller(
    controller_id: str, account: AccountDep, services: ServicesDep
) -> ControllerPublic:
    """Mark this controller as the one that drives for its driver."""
    with services.tx() as db:
        return _public(db, controllers.activate(db, account, controller_id))


@router.delete("/controllers/{controller_id}", status_code=204)
def delete_controller(controller_id: str, account: AccountDep, services: ServicesDep) -> Response:
    with services.tx() as db:
        controllers.delete(db, services.blobs, account, controller_id)
    return Response(status_code=204)


@router.get("/jobs/{job_id}/artifacts", tags=["jobs"])
def list_job_artifacts(job_id: str, account: AccountDep, services: ServicesDep) -> ArtifactsPublic:
    """Files a job produced: plots (PNG), FCD output, metrics, histories."""
    from service.domain import jobs

    with services.read() as db:
        jobs.get(db, account, job_id)
        rows = controllers.artifacts_of_job(db, account, job_id)
        return ArtifactsPublic(data=[_artifact(a) for a in rows], count=len(rows))


@router.get(
    "/artifacts/{artifact_id}/download",
    tags=["jobs"],
    response_class=Response,
    responses=ARTIFACT_FILE,
)
def download_artifact(artifact_id: str, account: AccountDep, services: ServicesDep) -> Response:
    with services.read() as db:
        artifact = controllers.get_artifact(db, account, artifact_id)
    return attachment(services.blobs.get(artifact.sha256), artifact.media_type, artifact.name)
