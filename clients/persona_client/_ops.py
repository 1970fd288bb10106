"""Every endpoint once: path, method, body and how to read the answer.

Both clients (sync and async) send these; only the I/O differs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from persona_client import models
from persona_client.models import JobPublic, JobsPublic

CONTENT_TYPES = {
    "csv": "text/csv",
    "parquet": "application/vnd.apache.parquet",
    "json": "application/json",
    "minari": "application/zip",  # a zipped Minari dataset (imports only)
}


@dataclass(frozen=True)
class Op:
    method: str
    path: str
    json: Any = None
    params: dict[str, Any] = field(default_factory=dict)
    content: bytes | None = None
    headers: dict[str, str] = field(default_factory=dict)
    parse: Callable[[Any], Any] | None = None  # None: JSON as is; "bytes" via raw=True
    raw: bool = False
    # With raw: answer (file name from Content-Disposition, bytes) instead of the bytes alone.
    named: bool = False

    def read(self, body: Any) -> Any:
        return self.parse(body) if self.parse else body

    def request_kwargs(self) -> dict[str, Any]:
        """The arguments of ``httpx.Client.request`` (and its async twin) for this call."""
        return {
            "method": self.method,
            "url": self.path,
            "json": self.json,
            "params": self.params or None,
            "content": self.content,
            "headers": self.headers or None,
        }


def _clean(params: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in params.items() if v is not None}


def _file(data: bytes | str | Path, fmt: str | None) -> tuple[bytes, str]:
    if isinstance(data, str | Path):
        path = Path(data)
        fmt = fmt or {".parquet": "parquet", ".json": "json"}.get(path.suffix.lower(), "csv")
        return path.read_bytes(), fmt
    return data, fmt or "csv"


def health() -> Op:
    return Op("GET", "/v1/health")


def me() -> Op:
    return Op("GET", "/v1/me", parse=models.WhoAmI.model_validate)


def create_account(name: str) -> Op:
    return Op(
        "POST", "/v1/accounts", json={"name": name}, parse=models.AccountCreated.model_validate
    )


def list_keys(account_id: str | None = None) -> Op:
    path = f"/v1/accounts/{account_id}/keys" if account_id else "/v1/me/keys"
    return Op("GET", path, parse=models.ApiKeysPublic.model_validate)


def create_key(account_id: str | None = None) -> Op:
    path = f"/v1/accounts/{account_id}/keys" if account_id else "/v1/me/keys"
    return Op("POST", path, parse=models.ApiKeyCreated.model_validate)


def revoke_key(key_id: str) -> Op:
    return Op("DELETE", f"/v1/keys/{key_id}")


def list_scenarios() -> Op:
    return Op("GET", "/v1/scenarios", parse=models.ScenariosPublic.model_validate)


def create_driver(name: str, description: str = "") -> Op:
    body = {"name": name, "description": description}
    return Op("POST", "/v1/drivers", json=body, parse=models.DriverPublic.model_validate)


def list_drivers(offset: int = 0, limit: int = 100) -> Op:
    params = {"offset": offset, "limit": limit}
    return Op("GET", "/v1/drivers", params=params, parse=models.DriversPublic.model_validate)


def get_driver(driver_id: str) -> Op:
    return Op("GET", f"/v1/drivers/{driver_id}", parse=models.DriverPublic.model_validate)


def delete_driver(driver_id: str) -> Op:
    return Op("DELETE", f"/v1/drivers/{driver_id}")


def upload_demonstration(
    driver_id: str, data: bytes | str | Path, *, format: str | None = None, name: str = ""
) -> Op:
    content, fmt = _file(data, format)
    return Op(
        "POST",
        f"/v1/drivers/{driver_id}/demonstrations",
        params={"format": fmt, "name": name},
        content=content,
        headers={"Content-Type": CONTENT_TYPES[fmt]},
        parse=models.DemonstrationPublic.model_validate,
    )


def import_demonstrations(data: bytes | str | Path, *, format: str | None = None) -> Op:
    content, fmt = _file(data, format)
    return Op(
        "POST",
        "/v1/demonstrations/import",
        params={"format": fmt},
        content=content,
        headers={"Content-Type": CONTENT_TYPES[fmt]},
        parse=models.ImportResult.model_validate,
    )


def record_persona(driver_id: str, **options: Any) -> Op:
    body = models.PersonaRecord(**options).model_dump(exclude_none=True)
    return Op(
        "POST",
        f"/v1/drivers/{driver_id}/demonstrations/persona",
        json=body,
        parse=models.DemonstrationPublic.model_validate,
    )


def list_demonstrations(driver_id: str | None = None, offset: int = 0, limit: int = 100) -> Op:
    params = _clean({"driver_id": driver_id, "offset": offset, "limit": limit})
    return Op(
        "GET", "/v1/demonstrations", params=params, parse=models.DemonstrationsPublic.model_validate
    )


def get_demonstration(demo_id: str) -> Op:
    return Op(
        "GET", f"/v1/demonstrations/{demo_id}", parse=models.DemonstrationPublic.model_validate
    )


def download_demonstration(demo_id: str, format: str = "parquet") -> Op:
    return Op("GET", f"/v1/demonstrations/{demo_id}/download", params={"format": format}, raw=True)


def delete_demonstration(demo_id: str) -> Op:
    return Op("DELETE", f"/v1/demonstrations/{demo_id}")


def create_session(scenario: str, **options: Any) -> Op:
    body = models.SessionCreate(scenario=scenario, **options).model_dump(exclude_none=True)
    return Op("POST", "/v1/sessions", json=body, parse=models.SessionPublic.model_validate)


def list_sessions() -> Op:
    return Op("GET", "/v1/sessions", parse=models.SessionsPublic.model_validate)


def get_session(session_id: str) -> Op:
    return Op("GET", f"/v1/sessions/{session_id}", parse=models.SessionPublic.model_validate)


def delete_session(session_id: str) -> Op:
    return Op("DELETE", f"/v1/sessions/{session_id}")


def step(session_id: str, **command: Any) -> Op:
    body = models.StepCommand(**command).to_worker()
    return Op("POST", f"/v1/sessions/{session_id}/step", json=body)


def save_session_demonstration(session_id: str, driver_id: str, name: str = "") -> Op:
    return Op(
        "POST",
        f"/v1/sessions/{session_id}/demonstration",
        json={"driver_id": driver_id, "name": name},
        parse=models.DemonstrationPublic.model_validate,
    )


# Jobs and controllers as plain JSON (dicts), for callers that want the service's answer as is.


def _idempotency(key: str | None) -> dict[str, str]:
    return {"Idempotency-Key": key} if key else {}


# A job's body: one of the kinds' request models, or the same as a dict.
JobBody = models.JobRequest | dict[str, Any]


def _body(body: Any) -> Any:
    """A request body given as a dict or as a pydantic model (e.g. a typed job request).

    A model goes whole, defaults included: the service reads it into the same model, so the
    body sent is the request the job stores."""
    if hasattr(body, "model_dump"):
        return body.model_dump(mode="json")
    return body


def create_job(body: JobBody, idempotency_key: str | None = None) -> Op:
    return Op("POST", "/v1/jobs", json=_body(body), headers=_idempotency(idempotency_key))


def get_job(job_id: str) -> Op:
    return Op("GET", f"/v1/jobs/{job_id}")


def list_jobs(**filters: Any) -> Op:
    return Op("GET", "/v1/jobs", params=_clean(filters))


def cancel_job(job_id: str) -> Op:
    return Op("POST", f"/v1/jobs/{job_id}/cancel")


def list_controllers(driver_id: str | None = None, offset: int = 0, limit: int = 100) -> Op:
    params = _clean({"driver_id": driver_id, "offset": offset, "limit": limit})
    return Op("GET", "/v1/controllers", params=params)


def get_controller(controller_id: str) -> Op:
    return Op("GET", f"/v1/controllers/{controller_id}")


# Typed twins: the same routes, requests built and answers read with the wire models.


def job(job_id: str) -> Op:
    return Op("GET", f"/v1/jobs/{job_id}", parse=JobPublic.model_validate)


def jobs(**filters: Any) -> Op:
    return Op("GET", "/v1/jobs", params=_clean(filters), parse=JobsPublic.model_validate)


def submit_job(body: JobBody, idempotency_key: str | None = None) -> Op:
    return Op(
        "POST",
        "/v1/jobs",
        json=_body(body),
        headers=_idempotency(idempotency_key),
        parse=JobPublic.model_validate,
    )


def train(
    driver_id: str,
    demonstration_ids: list[str],
    *,
    algorithm: str = "gbirl",
    config: dict[str, Any] | None = None,
    train_fraction: float | None = None,
    population: str | None = None,
    idempotency_key: str | None = None,
) -> Op:
    body = models.TrainRequest(
        kind="train",
        driver_id=driver_id,
        demonstration_ids=list(demonstration_ids),
        algorithm=algorithm,
        config=config or {},
        train_fraction=train_fraction,
        population=population,
    )
    return submit_job(body, idempotency_key)


def controllers(driver_id: str | None = None, offset: int = 0, limit: int = 100) -> Op:
    params = _clean({"driver_id": driver_id, "offset": offset, "limit": limit})
    return Op(
        "GET", "/v1/controllers", params=params, parse=models.ControllersPublic.model_validate
    )


def controller(controller_id: str) -> Op:
    return Op(
        "GET", f"/v1/controllers/{controller_id}", parse=models.ControllerPublic.model_validate
    )


def download_controller(controller_id: str) -> Op:
    return Op("GET", f"/v1/controllers/{controller_id}/download", raw=True)


def activate_controller(controller_id: str) -> Op:
    return Op(
        "POST",
        f"/v1/controllers/{controller_id}/activate",
        parse=models.ControllerPublic.model_validate,
    )


def delete_controller(controller_id: str) -> Op:
    return Op("DELETE", f"/v1/controllers/{controller_id}")


def create_evaluation(
    controller_ids: list[str],
    demonstration_ids: list[str],
    *,
    split: float | None = models.DEFAULT_EVALUATION_SPLIT,
    closed_loop: str = "sumo",
    plots: bool = True,
    idempotency_key: str | None = None,
) -> Op:
    body = models.EvaluationRequest(
        controller_ids=list(controller_ids),
        demonstration_ids=list(demonstration_ids),
        split=split,
        closed_loop=closed_loop,
        plots=plots,
    )
    return Op(
        "POST",
        "/v1/evaluations",
        json=_body(body),
        headers=_idempotency(idempotency_key),
        parse=JobPublic.model_validate,
    )


def get_evaluation(job_id: str) -> Op:
    return Op("GET", f"/v1/evaluations/{job_id}", parse=JobPublic.model_validate)


def create_run(
    scenario: str,
    controller_ids: list[str],
    *,
    duration_s: float,
    count: int | None = None,
    share: float | None = None,
    seed: int = 0,
    step_length: float | None = None,
    fcd_period_s: float | None = None,
    idempotency_key: str | None = None,
) -> Op:
    body = models.RunRequest(
        scenario=scenario,
        controller_ids=list(controller_ids),
        count=count,
        share=share,
        duration_s=duration_s,
        seed=seed,
        step_length=step_length,
        fcd_period_s=fcd_period_s,
    )
    return Op(
        "POST",
        "/v1/runs",
        json=_body(body),
        headers=_idempotency(idempotency_key),
        parse=JobPublic.model_validate,
    )


def list_runs(status: str | None = None, offset: int = 0, limit: int = 100) -> Op:
    params = _clean({"status": status, "offset": offset, "limit": limit})
    return Op("GET", "/v1/runs", params=params, parse=JobsPublic.model_validate)


def get_run(job_id: str) -> Op:
    return Op("GET", f"/v1/runs/{job_id}", parse=JobPublic.model_validate)


def list_artifacts(job_id: str) -> Op:
    return Op("GET", f"/v1/jobs/{job_id}/artifacts", parse=models.ArtifactsPublic.model_validate)


def download_artifact(artifact_id: str, *, named: bool = False) -> Op:
    return Op("GET", f"/v1/artifacts/{artifact_id}/download", raw=True, named=named)


def create_population(
    name: str | None = None,
    driver_ids: list[str] | None = None,
    *,
    idempotency_key: str | None = None,
) -> Op:
    body = models.PopulationRequest(
        name=name, driver_ids=list(driver_ids) if driver_ids is not None else None
    )
    return Op(
        "POST",
        "/v1/populations",
        json=_body(body),
        headers=_idempotency(idempotency_key),
        parse=JobPublic.model_validate,
    )


def populations(offset: int = 0, limit: int = 100) -> Op:
    params = {"offset": offset, "limit": limit}
    return Op(
        "GET", "/v1/populations", params=params, parse=models.PopulationsPublic.model_validate
    )


def population(population_id: str) -> Op:
    return Op(
        "GET", f"/v1/populations/{population_id}", parse=models.PopulationPublic.model_validate
    )


def population_artifact(population_id: str) -> Op:
    return Op("GET", f"/v1/populations/{population_id}/artifact")


def delete_population(population_id: str) -> Op:
    return Op("DELETE", f"/v1/populations/{population_id}")
