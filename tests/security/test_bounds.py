"""Finding 5 of the hardening review, its general part: client input answered with 500.

Reproduced first against the service as it was: ``?offset=9223372036854775808`` on the five
list routes, ``?after=2**63`` on a job's events and ``Last-Event-ID: 18446744073709551616``
raised OverflowError in the database driver (500); times of SQLite rows came back without a
timezone; validation errors and Starlette's own refusals (404 of an unknown path, 405) had
bodies other than the documented ``{"error": code, "detail": message}``. Each now answers a
4xx with that body, and OpenAPI documents it.
"""

from __future__ import annotations

import re
from datetime import datetime
from typing import Any

import httpx
import pytest
from persona_client.models import ErrorBody

from service.api.deps import MAX_EVENT_ID
from tests.conftest import RunningService

pytestmark = pytest.mark.timeout(120)

LIST_ROUTES = [
    "/v1/drivers",
    "/v1/demonstrations",
    "/v1/jobs",
    "/v1/controllers",
    "/v1/runs",
    "/v1/populations",
]
HUGE = [str(2**63), str(2**64), "9" * 40, "-1", "1e3", "nan"]


def _record_job(client: Any) -> str:
    driver = client.post("/v1/drivers", json={"name": "bounds"}).json()
    body = {"kind": "record", "driver_id": driver["id"], "duration_s": 5}
    response = client.post("/v1/jobs", json=body)
    assert response.status_code == 202, response.text
    return str(response.json()["id"])


def _assert_error(response: httpx.Response, status: int, code: str, where: str = "") -> None:
    assert response.status_code == status, response.text
    body = ErrorBody.model_validate(response.json())  # exactly the documented fields
    assert body.error == code and body.detail
    if where:
        assert where in body.detail, body.detail


@pytest.mark.parametrize("route", LIST_ROUTES)
@pytest.mark.parametrize("name", ["offset", "limit"])
def test_list_routes_bound_offset_and_limit(app_client: Any, route: str, name: str) -> None:
    for value in HUGE:
        response = app_client.get(route, params={name: value})
        _assert_error(response, 422, "invalid_input", f"query.{name}")
        assert response.json()["errors"][0]["loc"] == ["query", name]
    # The bounds themselves are fine and an empty page is not an error.
    for params in ({"offset": 10**9}, {"limit": 1000}, {"limit": 1, "offset": 0}):
        response = app_client.get(route, params=params)
        assert response.status_code == 200, response.text
    assert app_client.get(route, params={"offset": 10**9 + 1}).status_code == 422


def test_job_events_bound_after_and_last_event_id(app_client: Any) -> None:
    job_id = _record_job(app_client)
    url = f"/v1/jobs/{job_id}/events"
    for value in (str(MAX_EVENT_ID + 1), str(2**63), "9" * 400, "-1"):
        response = app_client.get(url, params={"after": value, "follow": False})
        _assert_error(response, 422, "invalid_input", "query.after")
    for value in (str(2**64), str(MAX_EVENT_ID + 1), "-1", "abc", "1.5", "9" * 400):
        response = app_client.get(url, params={"follow": False}, headers={"Last-Event-ID": value})
        _assert_error(response, 422, "invalid_input", "header.Last-Event-ID")

    # In range they still work: the largest id means "nothing newer", 0 means everything.
    everything = app_client.get(url, params={"follow": False}, headers={"Last-Event-ID": "0"})
    assert everything.status_code == 200 and "event: status" in everything.text
    newest = app_client.get(
        url, params={"follow": False}, headers={"Last-Event-ID": str(MAX_EVENT_ID)}
    )
    assert newest.status_code == 200 and "event: status" not in newest.text
    assert "event: end" in newest.text
    after_max = app_client.get(url, params={"follow": False, "after": MAX_EVENT_ID})
    assert after_max.status_code == 200 and "event: status" not in after_max.text


def test_bounds_through_the_real_service(service: RunningService) -> None:
    headers = {"Authorization": f"Bearer {service.admin_key}"}
    with httpx.Client(base_url=service.url, headers=headers, timeout=30) as client:
        for route in LIST_ROUTES:
            _assert_error(client.get(route, params={"offset": 2**63}), 422, "invalid_input")
        job_id = _record_job(client)
        url = f"/v1/jobs/{job_id}/events"
        _assert_error(client.get(url, params={"after": 2**63}), 422, "invalid_input")
        response = client.get(url, headers={"Last-Event-ID": str(2**64)})
        _assert_error(response, 422, "invalid_input", "Last-Event-ID")
        # The service still answers normally afterwards.
        assert client.get("/v1/drivers", params={"offset": 0}).status_code == 200


# Timestamps ------------------------------------------------------------------------------------

ISO_TIME = re.compile(r"^\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}")


def _times(value: Any, path: str = "") -> list[tuple[str, str]]:
    """Every string in a JSON document that looks like a date-time, with where it is."""
    if isinstance(value, dict):
        return [t for k, v in value.items() for t in _times(v, f"{path}.{k}")]
    if isinstance(value, list):
        return [t for i, v in enumerate(value) for t in _times(v, f"{path}[{i}]")]
    if isinstance(value, str) and ISO_TIME.match(value):
        return [(path, value)]
    return []


def test_every_timestamp_carries_a_timezone(service: RunningService) -> None:
    headers = {"Authorization": f"Bearer {service.admin_key}"}
    with httpx.Client(base_url=service.url, headers=headers, timeout=30) as client:
        other = client.post("/v1/accounts", json={"name": "times"}).json()
        assert other["account"]["created_at"]
        job_id = _record_job(client)
        driver_id = client.get("/v1/drivers").json()["data"][0]["id"]
        csv = "t,speed,gap,leader_speed\n" + "".join(
            f"{i / 10:.1f},10.0,20.0,10.0\n" for i in range(100)
        )
        upload = client.post(
            f"/v1/drivers/{driver_id}/demonstrations",
            content=csv,
            headers={"Content-Type": "text/csv"},
        )
        assert upload.status_code == 201, upload.text
        answers = {
            "me": client.get("/v1/me"),
            "accounts": client.get("/v1/accounts"),
            "drivers": client.get("/v1/drivers"),
            "driver": client.get(f"/v1/drivers/{driver_id}"),
            "demonstrations": client.get("/v1/demonstrations"),
            "demonstration": client.get(f"/v1/demonstrations/{upload.json()['id']}"),
            "jobs": client.get("/v1/jobs"),
            "job": client.get(f"/v1/jobs/{job_id}"),
            "runs": client.get("/v1/runs"),
            "controllers": client.get("/v1/controllers"),
        }
        events = client.get(f"/v1/jobs/{job_id}/events", params={"follow": False})
    found: list[tuple[str, str]] = []
    for name, response in answers.items():
        assert response.status_code == 200, (name, response.text)
        found += [(f"{name}{where}", value) for where, value in _times(response.json())]
    import json

    for line in events.text.splitlines():
        if line.startswith("data: "):
            found += [(f"events{w}", v) for w, v in _times(json.loads(line[6:]))]
    # The SQLite rows read back (not just the objects created in this request) are all here.
    names = {where.split(".")[0].split("[")[0] for where, _ in found}
    assert {"me", "accounts", "drivers", "demonstrations", "jobs", "events"} <= names
    for where, value in found:
        parsed = datetime.fromisoformat(value)
        assert parsed.utcoffset() is not None and parsed.utcoffset().total_seconds() == 0, (
            where,
            value,
        )


# Error bodies ----------------------------------------------------------------------------------


def test_every_refusal_has_the_documented_body(app_client: Any) -> None:
    cases = [
        (app_client.get("/v1/nowhere"), 404, "not_found"),
        (app_client.put("/v1/drivers"), 405, "method_not_allowed"),
        (app_client.get("/v1/drivers/drv_missing"), 404, "not_found"),
        (app_client.get("/v1/me", headers={"Authorization": "Bearer nope"}), 401, "unauthorized"),
        (app_client.post("/v1/drivers", json={"name": ""}), 422, "invalid_input"),
        (app_client.post("/v1/drivers", content=b"{not json"), 422, "invalid_input"),
        (app_client.post("/v1/drivers", json=[1, 2]), 422, "invalid_input"),
        (app_client.post("/v1/jobs", json={"kind": "nope"}), 422, "invalid_input"),
        (app_client.get("/v1/jobs", params={"limit": 0}), 422, "invalid_input"),
    ]
    for response, status, code in cases:
        _assert_error(response, status, code)
    # 405 names every method the path has, not only the first route's.
    allow = app_client.put("/v1/drivers").headers["allow"]
    assert set(allow.replace(" ", "").split(",")) == {"GET", "POST"}
    # The input is not echoed back, however long it is.
    long = app_client.post("/v1/drivers", json={"name": "x" * 50_000})
    _assert_error(long, 422, "invalid_input", "body.name")
    assert len(long.content) < 5_000


def test_openapi_documents_the_error_body_for_every_operation(app_client: Any) -> None:
    spec = app_client.get("/openapi.json").json()
    assert "HTTPValidationError" not in spec["components"]["schemas"]
    error = spec["components"]["schemas"]["ErrorBody"]
    assert set(error["required"]) == {"error", "detail"}
    for path, item in spec["paths"].items():
        for method, operation in item.items():
            for status in ("401", "404", "422", "429"):
                ref = operation["responses"][status]["content"]["application/json"]["schema"]
                assert ref == {"$ref": "#/components/schemas/ErrorBody"}, (method, path, status)


def test_filters_and_names_are_bounded_before_any_lookup(app_client: Any) -> None:
    long = "x" * 5_000
    for url, params in (
        ("/v1/jobs", {"status": long}),
        ("/v1/jobs", {"kind": long}),
        ("/v1/jobs", {"driver_id": long}),
        ("/v1/runs", {"status": long}),
        ("/v1/controllers", {"driver_id": long}),
    ):
        _assert_error(app_client.get(url, params=params), 422, "invalid_input", "query.")
    # An unknown scenario's name is not echoed back at any length.
    _assert_error(app_client.get(f"/v1/scenarios/{long}"), 422, "invalid_input", "path.name")


def test_downloads_are_documented_as_bytes(app_client: Any) -> None:
    paths = app_client.get("/openapi.json").json()["paths"]
    controller = paths["/v1/controllers/{controller_id}/download"]["get"]["responses"]["200"]
    artifact = paths["/v1/artifacts/{artifact_id}/download"]["get"]["responses"]["200"]
    assert list(controller["content"]) == ["application/octet-stream"]
    assert list(artifact["content"]) == ["*/*"]
