"""Authorization held in the outside review (91 cross-account checks); this keeps it tested.

One account (alice) owns one object of every kind, made through the real service with a real
job worker: a driver, a demonstration, a live session, a trained controller, a job with an
artifact, an evaluation, a run and a population model. A second account (bob) then calls every
operation of the OpenAPI schema that takes an id, with alice's ids in the path and in the body.
Every answer must be 404 (never 2xx, never a hint that the object exists), and afterwards
alice's objects are all there, unchanged. The sweep is driven by the schema, so a new route
with an id that is not covered here fails the test instead of escaping it.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.integration.jobs.harness import (
    Service,
    idm_follower_csv,
    new_account,
    new_driver_with_demo,
    wait_job,
)

pytestmark = [pytest.mark.sumo, pytest.mark.slow]

# Path parameter -> which of alice's objects it names.
PARAMS = {
    "driver_id": "driver",
    "demo_id": "demo",
    "session_id": "session",
    "job_id": "job",
    "controller_id": "controller",
    "artifact_id": "artifact",
    "account_id": "account",
    "key_id": "key",
    "population_id": "population",
}
# Routes answered for everybody (no object behind the id) or admin-only (404 for bob anyway).
PUBLIC_PATHS = {"/v1/scenarios/{name}"}


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    data = Path(tmp_path_factory.mktemp("authz")) / "data"
    service = Service(
        data, PERSONA_EXECUTOR="local", PERSONA_WORKERS="1", PERSONA_POPULATION_MIN_DRIVERS="3"
    ).start()
    alice, bob = new_account(service, "alice"), new_account(service, "bob")
    try:
        driver_id, demo_id = new_driver_with_demo(alice, seconds=30)
        train = alice.post(
            "/v1/jobs",
            json={"kind": "train", "driver_id": driver_id, "demonstration_ids": [demo_id],
                  "algorithm": "idm_default"},
        )  # fmt: skip
        assert train.status_code == 202, train.text
        controller_id = wait_job(alice, train.json()["id"], 120)["result"]["controller_id"]
        evaluation = alice.post(
            "/v1/evaluations",
            json={"controller_ids": [controller_id], "demonstration_ids": [demo_id],
                  "closed_loop": "numpy"},
        )  # fmt: skip
        assert evaluation.status_code == 202, evaluation.text
        run = alice.post(
            "/v1/runs",
            json={"scenario": "ring_road", "controller_ids": [controller_id], "count": 2,
                  "duration_s": 5},
        )  # fmt: skip
        assert run.status_code == 202, run.text
        for _ in range(2):
            new_driver_with_demo(alice, seconds=30)
        population = alice.post("/v1/populations", json={"name": "alice's"})
        assert population.status_code == 202, population.text
        for job in (evaluation, run, population):
            assert wait_job(alice, job.json()["id"], 180)["status"] == "succeeded"
        artifacts = alice.get(f"/v1/jobs/{run.json()['id']}/artifacts").json()["data"]
        assert artifacts
        session = alice.post("/v1/sessions", json={"scenario": "leader_replay"})
        assert session.status_code == 201, session.text
        me = alice.get("/v1/me").json()["account"]
        keys = alice.get("/v1/me/keys")
        ids = {
            "driver": driver_id,
            "demo": demo_id,
            "session": session.json()["id"],
            "job": run.json()["id"],
            "evaluation": evaluation.json()["id"],
            "controller": controller_id,
            "artifact": artifacts[0]["id"],
            "account": me["id"],
            "key": keys.json()["data"][0]["id"] if keys.status_code == 200 else "key_none",
            "population": wait_job(alice, population.json()["id"], 1)["result"]["population_id"],
        }
        yield {"service": service, "alice": alice, "bob": bob, "ids": ids}
    finally:
        alice.close()
        bob.close()
        service.stop()


def _body(path: str, method: str, ids: dict[str, str], bob_driver: str) -> dict[str, Any]:
    """A body that is valid apart from naming alice's objects, so validation cannot mask a
    missing ownership check."""
    if path.endswith("/step"):
        return {"json": {"acceleration": 0.5}}
    if path.endswith("/sessions/{session_id}/demonstration"):
        return {"json": {"driver_id": bob_driver}}
    if path.endswith("/demonstrations/persona"):
        return {"json": {"duration_s": 1}}
    if path == "/v1/drivers/{driver_id}/demonstrations" and method == "post":
        return {"content": idm_follower_csv(5), "headers": {"Content-Type": "text/csv"}}
    return {}


def _snapshot(alice: httpx.Client, ids: dict[str, str]) -> dict[str, Any]:
    return {
        "driver": alice.get(f"/v1/drivers/{ids['driver']}").json(),
        "demo": alice.get(f"/v1/demonstrations/{ids['demo']}").json(),
        "controller": alice.get(f"/v1/controllers/{ids['controller']}").json(),
        "job": alice.get(f"/v1/jobs/{ids['job']}").json()["status"],
        "artifact": alice.get(f"/v1/artifacts/{ids['artifact']}/download").content,
        "session": alice.get(f"/v1/sessions/{ids['session']}").json()["steps"],
        "population": alice.get(f"/v1/populations/{ids['population']}").json(),
    }


def test_no_route_reveals_or_changes_another_accounts_objects(world: dict[str, Any]) -> None:
    alice, bob, ids = world["alice"], world["bob"], world["ids"]
    before = _snapshot(alice, ids)
    bob_driver, bob_demo = new_driver_with_demo(bob, seconds=30)
    schema = bob.get("/openapi.json").json()
    checked: list[str] = []
    for path, operations in schema["paths"].items():
        names = [seg[1:-1] for seg in path.split("/") if seg.startswith("{")]
        if not names or path in PUBLIC_PATHS:
            continue
        for method in operations:
            unknown = [n for n in names if n not in PARAMS]
            assert not unknown, f"{method.upper()} {path}: add {unknown} to PARAMS"
            kinds = [PARAMS[n] for n in names]
            # /v1/evaluations/{job_id} names an evaluation, /v1/runs/{job_id} a run.
            if path.startswith("/v1/evaluations/"):
                kinds = ["evaluation"]
            url = path
            for name, kind in zip(names, kinds, strict=True):
                url = url.replace("{" + name + "}", ids[kind])
            answer = bob.request(method, url, **_body(path, method, ids, bob_driver))
            assert answer.status_code == 404, f"{method.upper()} {url}: {answer.status_code}"
            assert ids[kinds[0]] not in answer.text or "not found" in answer.text
            checked.append(f"{method.upper()} {path}")
    # Ids inside bodies.
    bodies = [
        ("/v1/jobs", {"kind": "train", "driver_id": ids["driver"],
                      "demonstration_ids": [ids["demo"]], "algorithm": "idm_default"}),
        ("/v1/jobs", {"kind": "train", "driver_id": bob_driver,
                      "demonstration_ids": [ids["demo"]], "algorithm": "idm_default"}),
        ("/v1/jobs", {"kind": "record", "driver_id": ids["driver"], "duration_s": 1}),
        ("/v1/evaluations", {"controller_ids": [ids["controller"]],
                             "demonstration_ids": [ids["demo"]]}),
        ("/v1/runs", {"scenario": "ring_road", "controller_ids": [ids["controller"]],
                      "count": 1, "duration_s": 5}),
        ("/v1/sessions", {"scenario": "leader_replay", "driver_id": ids["driver"]}),
        ("/v1/sessions", {"scenario": "leader_replay",
                          "ego": {"controller_id": ids["controller"]}}),
        ("/v1/populations", {"driver_ids": [bob_driver, ids["driver"]]}),
        ("/v1/jobs", {"kind": "train", "driver_id": bob_driver,
                      "demonstration_ids": [bob_demo], "population": ids["population"]}),
    ]  # fmt: skip
    for url, body in bodies:
        answer = bob.post(url, json=body)
        assert answer.status_code == 404, f"POST {url} {body}: {answer.status_code} {answer.text}"
    # List filters show nothing of alice's.
    for url in (
        f"/v1/demonstrations?driver_id={ids['driver']}",
        f"/v1/controllers?driver_id={ids['driver']}",
        "/v1/jobs",
        "/v1/runs",
        "/v1/sessions",
        "/v1/populations",
    ):
        answer = bob.get(url)
        assert answer.status_code in (200, 404), url
        if answer.status_code == 200:
            assert not [o for o in answer.json()["data"] if o.get("id") in ids.values()], url
    # An Idempotency-Key alice used does not hand bob her job.
    key = {"Idempotency-Key": "shared-key"}
    mine = alice.post("/v1/jobs", json={"kind": "record", "driver_id": ids["driver"],
                                        "duration_s": 1}, headers=key)  # fmt: skip
    theirs = bob.post("/v1/jobs", json={"kind": "record", "driver_id": bob_driver,
                                        "duration_s": 1}, headers=key)  # fmt: skip
    assert mine.status_code == 202 and theirs.status_code == 202
    assert mine.json()["id"] != theirs.json()["id"]
    # The WebSocket of alice's session refuses bob.
    ws_url = world["service"].url.replace("http", "ws") + f"/v1/sessions/{ids['session']}/stream"
    from httpx_ws import WebSocketDisconnect, connect_ws

    bob_key = bob.headers["Authorization"][7:]
    # Refused at the handshake or closed at once with a close code: either way no step.
    with (
        pytest.raises((WebSocketDisconnect, Exception)),  # noqa: B017
        connect_ws(ws_url + f"?key={bob_key}", bob) as ws,
    ):
        ws.send_json({"acceleration": 1.0})
        ws.receive_json(timeout=5)
    assert len(checked) >= 20, checked
    assert _snapshot(alice, ids) == before
