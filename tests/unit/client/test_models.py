"""The wire models belong to the client; the service uses them and adds only its own checks."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from persona_client import Client, PersonaError, models
from persona_client import ValidationError as ClientValidationError
from pydantic import ValidationError

from service.domain import evaluations, personas, runs, schemas, training
from service.sim.vtype import VTYPE_PARAMS
from tests.conftest import ADMIN_KEY, idm_follower
from tests.support import AppTransport

ROOT = Path(__file__).resolve().parents[3]


def test_the_service_serves_the_clients_models() -> None:
    assert training.TrainRequest is models.TrainRequest
    assert evaluations.EvaluationRequest is models.EvaluationRequest
    assert runs.RunRequest is models.RunRequest
    assert issubclass(schemas.PersonaRecord, models.PersonaRecord)
    assert issubclass(personas.RecordRequest, models.RecordRequest)
    assert issubclass(personas.RecordRequest, schemas.PersonaRecord)


def test_the_persona_params_bound_is_the_services_allow_list() -> None:
    assert len(VTYPE_PARAMS) == models.MAX_PERSONA_PARAMS


def test_vtype_params_are_checked_by_the_service_not_by_the_wire_model() -> None:
    unknown = {"driver_id": "drv_1", "kind": "record", "params": {"edgeData": 1.0}}
    assert models.RecordRequest.model_validate(unknown).params == {"edgeData": 1.0}
    for checked in (schemas.PersonaRecord, personas.RecordRequest):
        with pytest.raises(ValidationError, match="edgeData"):
            checked.model_validate(unknown)
    aliased = personas.RecordRequest.model_validate({**unknown, "params": {"T": 1.2}})
    assert aliased.params == {"tau": 1.2}


def test_importing_the_client_loads_no_part_of_the_service() -> None:
    # Only the client's folder on the path: an import of the service would fail here.
    probe = (
        "import json, sys, persona_client, persona_client.models; "
        "heavy = {'service', 'fastapi', 'sqlalchemy', 'torch', 'libsumo', 'traci'}; "
        "print(json.dumps(sorted(heavy & {m.split('.')[0] for m in sys.modules})))"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT / "clients")}
    result = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=ROOT / "clients",
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout) == []


def _sent_bodies() -> tuple[Client, list[tuple[str, dict]]]:
    sent: list[tuple[str, dict]] = []

    def handler(request: httpx.Request) -> httpx.Response:
        sent.append((request.url.path, json.loads(request.content)))
        return httpx.Response(422, json={"error": "invalid_input", "detail": "stop here"})

    return Client("http://test", api_key="k", transport=httpx.MockTransport(handler)), sent


def test_job_requests_are_built_with_the_wire_models() -> None:
    client, sent = _sent_bodies()
    for call in (
        lambda: client.train("drv_1", ["dem_1", "dem_1"], train_fraction=0.7),
        lambda: client.create_evaluation(["ctl_1"], ["dem_1"], split=None),
        lambda: client.create_run("ring_road", ["ctl_1"], duration_s=60, share=0.5),
    ):
        with pytest.raises(PersonaError):
            call()
    (train_path, train), (eval_path, evaluation), (run_path, run) = sent
    assert train_path == "/v1/jobs" and train["kind"] == "train"
    assert train["train_fraction"] == 0.7 and train["demonstration_ids"] == ["dem_1", "dem_1"]
    # null means "score whole demonstrations": it must reach the service, not its default.
    assert eval_path == "/v1/evaluations" and evaluation["split"] is None
    assert run_path == "/v1/runs" and (run["share"], run["count"]) == (0.5, None)
    assert models.RunRequest.model_validate(run).duration_s == 60


def test_bad_job_requests_are_refused_before_anything_is_sent() -> None:
    client, sent = _sent_bodies()
    with pytest.raises(ValidationError, match="exactly one of count"):
        client.create_run("ring_road", ["ctl_1"], duration_s=60)
    with pytest.raises(ValidationError, match="duration_s"):
        client.create_run("ring_road", ["ctl_1"], duration_s=10**6, count=1)
    with pytest.raises(ValidationError, match="demonstration_ids"):
        client.train("drv_1", [])
    assert sent == []


def test_typed_job_requests_against_the_app(app_client) -> None:  # type: ignore[no-untyped-def]
    client = Client("http://test", api_key=ADMIN_KEY, transport=AppTransport(app_client))
    driver = client.create_driver("alice")
    demo = client.upload_demonstration(driver.id, idm_follower(100).to_csv(index=False).encode())
    job = client.train(driver.id, [demo.id, demo.id], algorithm="idm", train_fraction=0.7)
    # The service read the client's model and stored it normalised, defaults filled in.
    assert (job.kind, job.status) == ("train", "queued")
    assert job.request["train_fraction"] == 0.7 and job.request["demonstration_ids"] == [demo.id]
    # What only the service knows is checked there: a scenario that does not exist.
    with pytest.raises(ClientValidationError, match="no_such_road"):
        client.create_run("no_such_road", ["ctl_0123456789abcdef"], duration_s=5, count=1)
    with pytest.raises(ClientValidationError, match="edgeData"):
        client.record_persona(driver.id, params={"edgeData": 1.0}, duration_s=1)
    assert [j.id for j in client.jobs().data] == [job.id]
