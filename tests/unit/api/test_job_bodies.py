"""Typed job bodies: what /openapi.json documents, what a bad body answers, and what an
Idempotency-Key compares."""

from __future__ import annotations

from typing import Any

import pytest

from service.app import create_app
from service.config import Settings
from service.domain.kinds import KINDS

REF = "#/components/schemas/{model}"


@pytest.fixture(scope="module")
def openapi(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    settings = Settings(
        data_dir=tmp_path_factory.mktemp("data"), admin_key="pk_test_admin_key", executor="none"
    )
    return create_app(settings, start_executor=False).openapi()


def comparable(schema: Any) -> Any:
    # FastAPI's document may leave out titles and a null default; all else must agree.
    if isinstance(schema, dict):
        return {
            k: comparable(v)
            for k, v in schema.items()
            if k != "title" and not (k == "default" and v is None)
        }
    if isinstance(schema, list):
        return [comparable(v) for v in schema]
    return schema


def body_schema(openapi: dict[str, Any], path: str) -> dict[str, Any]:
    body = openapi["paths"][path]["post"]["requestBody"]
    assert body["required"] is True
    schema: dict[str, Any] = body["content"]["application/json"]["schema"]
    return schema


def test_openapi_documents_every_field_of_every_kind(openapi: dict[str, Any]) -> None:
    components = openapi["components"]["schemas"]
    union = body_schema(openapi, "/v1/jobs")
    mapping = {kind.name: REF.format(model=kind.request_model.__name__) for kind in KINDS}
    assert union["discriminator"] == {"propertyName": "kind", "mapping": mapping}
    assert sorted(ref["$ref"] for ref in union["oneOf"]) == sorted(mapping.values())
    for kind in KINDS:
        model = kind.request_model
        documented = components[model.__name__]["properties"]
        # Every field with its type, bounds and description, exactly as the model states them.
        expected = model.model_json_schema(ref_template=REF)["properties"]
        assert comparable(documented) == comparable(expected), kind.name
        assert set(documented) == set(model.model_fields)


def test_openapi_shows_bounds_of_the_per_kind_routes(openapi: dict[str, Any]) -> None:
    components = openapi["components"]["schemas"]
    assert body_schema(openapi, "/v1/runs")["$ref"] == REF.format(model="RunRequest")
    evaluation = body_schema(openapi, "/v1/evaluations")
    assert evaluation["$ref"] == REF.format(model="EvaluationRequest")
    run = components["RunRequest"]["properties"]
    assert run["duration_s"]["maximum"] == 3600 and run["duration_s"]["exclusiveMinimum"] == 0
    assert run["controller_ids"]["minItems"] == 1 and run["controller_ids"]["maxItems"] == 10
    split = components["EvaluationRequest"]["properties"]["split"]["anyOf"][0]
    assert split["exclusiveMinimum"] == 0 and split["exclusiveMaximum"] == 1
    train = components["TrainRequest"]["properties"]
    assert train["demonstration_ids"]["maxItems"] == 1000 and train["algorithm"]["maxLength"] == 40
    for name in ("TrainRequest", "RecordRequest", "EvaluationRequest", "RunRequest"):
        assert components[name]["additionalProperties"] is False  # unknown fields are a 422


def assert_invalid(response: Any, where: str) -> None:
    assert response.status_code == 422, response.text
    body = response.json()
    assert body["error"] == "invalid_input" and where in body["detail"], body
    assert all({"loc", "msg", "type"} <= set(e) for e in body["errors"])


def test_bad_bodies_answer_invalid_input(app_client) -> None:  # type: ignore[no-untyped-def]
    run = {"scenario": "ring_road", "controller_ids": ["ctl_x"], "duration_s": 5, "count": 1}
    assert_invalid(app_client.post("/v1/jobs", json={"kind": "nope"}), "'nope'")
    assert_invalid(app_client.post("/v1/jobs", json={"driver_id": "drv_x"}), "kind")
    assert_invalid(app_client.post("/v1/jobs", json=[1, 2]), "body")
    for route in ("/v1/jobs", "/v1/runs", "/v1/evaluations"):
        assert_invalid(app_client.post(route), "body")  # no body at all
        not_json = {"Content-Type": "application/json"}
        assert_invalid(app_client.post(route, content=b"{not json", headers=not_json), "body")
    assert_invalid(app_client.post("/v1/jobs", json={**run, "kind": "run", "count": 0}), "count")
    assert_invalid(app_client.post("/v1/runs", json={**run, "kind": "evaluate"}), "body.kind")
    assert_invalid(app_client.post("/v1/runs", json={**run, "share": 0.5}), "exactly one")
    assert_invalid(app_client.post("/v1/evaluations", json={"controller_ids": []}), "controller")
    unknown = {"kind": "record", "driver_id": "drv_x", "duration_s": 30, "colour": "red"}
    assert_invalid(app_client.post("/v1/jobs", json=unknown), "colour")
    assert app_client.get("/v1/jobs").json()["count"] == 0


def test_idempotency_compares_bodies_as_sent(app_client) -> None:  # type: ignore[no-untyped-def]
    driver = app_client.post("/v1/drivers", json={"name": "idem"}).json()
    body = {"kind": "record", "driver_id": driver["id"], "duration_s": 30}
    key = {"Idempotency-Key": "as-sent"}
    first = app_client.post("/v1/jobs", json=body, headers=key)
    assert first.status_code == 202, first.text
    reordered = dict(reversed(list(body.items())))
    again = app_client.post("/v1/jobs", json=reordered, headers=key)
    assert again.status_code == 200 and again.json()["id"] == first.json()["id"]
    # The model reads 30 and 30.0 alike, but the key compares what was sent: another body.
    other = app_client.post("/v1/jobs", json={**body, "duration_s": 30.0}, headers=key)
    assert other.status_code == 409 and other.json()["error"] == "conflict"
    # A default spelled out is another body too (as it was before the bodies were typed).
    spelled = app_client.post("/v1/jobs", json={**body, "seed": 0}, headers=key)
    assert spelled.status_code == 409
    assert app_client.get("/v1/jobs").json()["count"] == 1
