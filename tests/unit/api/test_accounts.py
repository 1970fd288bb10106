"""Keys, accounts and isolation between accounts."""

from __future__ import annotations

from tests.conftest import idm_follower


def test_health_needs_no_key(app_client) -> None:  # type: ignore[no-untyped-def]
    del app_client.headers["Authorization"]
    assert app_client.get("/v1/health").json()["status"] == "ok"
    response = app_client.get("/v1/drivers")
    assert response.status_code == 401
    assert response.json()["error"] == "unauthorized"
    bad = app_client.get("/v1/drivers", headers={"Authorization": "Bearer nope"})
    assert bad.status_code == 401


def test_docs_need_no_key(app_client) -> None:  # type: ignore[no-untyped-def]
    del app_client.headers["Authorization"]
    assert app_client.get("/openapi.json").status_code == 200
    ops = {
        op["operationId"]
        for p in app_client.get("/openapi.json").json()["paths"].values()
        for op in p.values()
    }
    assert "list_drivers" in ops and "upload_demonstration" in ops


def test_accounts_are_isolated(app_client) -> None:  # type: ignore[no-untyped-def]
    alice = app_client.post("/v1/accounts", json={"name": "alice"}).json()
    bob = app_client.post("/v1/accounts", json={"name": "bob"}).json()
    as_alice = {"Authorization": f"Bearer {alice['api_key']}"}
    as_bob = {"Authorization": f"Bearer {bob['api_key']}"}
    driver = app_client.post("/v1/drivers", json={"name": "a1"}, headers=as_alice).json()
    demo = app_client.post(
        f"/v1/drivers/{driver['id']}/demonstrations",
        content=idm_follower(50).to_csv(index=False),
        headers={**as_alice, "Content-Type": "text/csv"},
    ).json()
    assert app_client.get(f"/v1/drivers/{driver['id']}", headers=as_bob).status_code == 404
    assert app_client.get(f"/v1/demonstrations/{demo['id']}", headers=as_bob).status_code == 404
    assert app_client.delete(f"/v1/drivers/{driver['id']}", headers=as_bob).status_code == 404
    assert app_client.get("/v1/drivers", headers=as_bob).json()["count"] == 0
    assert app_client.get("/v1/demonstrations", headers=as_bob).json()["count"] == 0
    # Non-admins cannot manage accounts; the route does not even admit it exists.
    assert app_client.post("/v1/accounts", json={"name": "eve"}, headers=as_bob).status_code == 404
    assert app_client.post("/v1/accounts", json={"name": "alice"}).status_code == 409


def test_generated_admin_key_is_written_once(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.config import Settings

    settings = Settings(data_dir=tmp_path, executor="none")
    with TestClient(create_app(settings)) as client:
        key = settings.admin_key_file.read_text().strip()
        assert client.get("/v1/me", headers={"Authorization": f"Bearer {key}"}).json()["account"][
            "is_admin"
        ]
    assert (settings.admin_key_file.stat().st_mode & 0o777) == 0o600
    with TestClient(create_app(settings)):
        assert settings.admin_key_file.read_text().strip() == key


# Keys: list, create, revoke (rotation) ---------------------------------------------------------


def _bearer(key: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {key}"}


def test_keys_are_listed_without_the_keys_themselves(app_client) -> None:  # type: ignore[no-untyped-def]
    alice = app_client.post("/v1/accounts", json={"name": "alice"}).json()
    mine = app_client.get("/v1/me/keys", headers=_bearer(alice["api_key"]))
    assert mine.status_code == 200, mine.text
    body = mine.json()
    assert body["count"] == 1
    (key,) = body["data"]
    assert key["account_id"] == alice["account"]["id"]
    assert key["prefix"] == alice["api_key"][:10] and key["revoked"] is False
    assert key["revoked_at"] is None and key["created_at"]
    assert alice["api_key"] not in mine.text  # only the prefix, never the key or its hash
    admin_view = app_client.get(f"/v1/accounts/{alice['account']['id']}/keys")
    assert admin_view.status_code == 200 and admin_view.json() == body
    assert app_client.get("/v1/accounts/acc_nope/keys").status_code == 404


def test_rotation_create_then_revoke_the_old_key(app_client) -> None:  # type: ignore[no-untyped-def]
    alice = app_client.post("/v1/accounts", json={"name": "alice"}).json()
    old = alice["api_key"]
    created = app_client.post("/v1/me/keys", headers=_bearer(old))
    assert created.status_code == 201, created.text
    new = created.json()["api_key"]
    old_id = app_client.get("/v1/me/keys", headers=_bearer(new)).json()["data"][0]["id"]
    assert app_client.delete(f"/v1/keys/{old_id}", headers=_bearer(new)).status_code == 204
    # Revoked means refused on the very next request.
    refused = app_client.get("/v1/me", headers=_bearer(old))
    assert refused.status_code == 401
    assert refused.json() == {"error": "unauthorized", "detail": "unknown or revoked API key"}
    assert app_client.get("/v1/me", headers=_bearer(new)).status_code == 200
    listed = app_client.get("/v1/me/keys", headers=_bearer(new)).json()["data"]
    assert [(k["id"] == old_id, k["revoked"]) for k in listed] == [(True, True), (False, False)]
    assert listed[0]["revoked_at"] is not None
    # Revoking again is a no-op.
    assert app_client.delete(f"/v1/keys/{old_id}", headers=_bearer(new)).status_code == 204


def test_a_key_of_another_account_is_not_found(app_client) -> None:  # type: ignore[no-untyped-def]
    alice = app_client.post("/v1/accounts", json={"name": "alice"}).json()
    bob = app_client.post("/v1/accounts", json={"name": "bob"}).json()
    bob_key = app_client.get("/v1/me/keys", headers=_bearer(bob["api_key"])).json()["data"][0]
    stolen = app_client.delete(f"/v1/keys/{bob_key['id']}", headers=_bearer(alice["api_key"]))
    assert stolen.status_code == 404 and stolen.json()["error"] == "not_found"
    assert (
        app_client.delete("/v1/keys/key_nope", headers=_bearer(alice["api_key"])).status_code == 404
    )
    # Non-admins cannot list or mint another account's keys (the routes do not even exist).
    other = f"/v1/accounts/{bob['account']['id']}/keys"
    assert app_client.get(other, headers=_bearer(alice["api_key"])).status_code == 404
    assert app_client.post(other, headers=_bearer(alice["api_key"])).status_code == 404
    assert app_client.get("/v1/me", headers=_bearer(bob["api_key"])).status_code == 200
    # The admin can revoke anyone's key.
    assert app_client.delete(f"/v1/keys/{bob_key['id']}").status_code == 204
    assert app_client.get("/v1/me", headers=_bearer(bob["api_key"])).status_code == 401


def test_the_environment_admin_key_cannot_be_revoked_by_the_api(app_client) -> None:  # type: ignore[no-untyped-def]
    me = app_client.get("/v1/me").json()["account"]
    (env_key,) = app_client.get(f"/v1/accounts/{me['id']}/keys").json()["data"]
    response = app_client.delete(f"/v1/keys/{env_key['id']}")
    assert response.status_code == 409, response.text
    assert "PERSONA_ADMIN_KEY" in response.json()["detail"]
    assert app_client.get("/v1/me").status_code == 200


def test_working_keys_per_account_are_capped(app_client) -> None:  # type: ignore[no-untyped-def]
    from service.domain.accounts import MAX_ACTIVE_KEYS

    alice = app_client.post("/v1/accounts", json={"name": "alice"}).json()
    as_alice = _bearer(alice["api_key"])
    for _ in range(MAX_ACTIVE_KEYS - 1):
        assert app_client.post("/v1/me/keys", headers=as_alice).status_code == 201
    refused = app_client.post("/v1/me/keys", headers=as_alice)
    assert refused.status_code == 409 and "revoke one first" in refused.json()["detail"]
    spare = app_client.get("/v1/me/keys", headers=as_alice).json()["data"][-1]["id"]
    assert app_client.delete(f"/v1/keys/{spare}", headers=as_alice).status_code == 204
    assert app_client.post("/v1/me/keys", headers=as_alice).status_code == 201


def test_active_jobs_per_account_are_capped(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.config import Settings
    from tests.conftest import ADMIN_KEY

    settings = Settings(
        data_dir=tmp_path, admin_key=ADMIN_KEY, executor="none", max_active_jobs_per_account=2
    )
    with TestClient(create_app(settings)) as client:
        client.headers["Authorization"] = f"Bearer {ADMIN_KEY}"
        driver = client.post("/v1/drivers", json={"name": "d"}).json()["id"]
        body = {"kind": "record", "driver_id": driver, "duration_s": 5}
        first = client.post("/v1/jobs", json={**body, "seed": 1}, headers={"Idempotency-Key": "a"})
        assert first.status_code == 202
        assert client.post("/v1/jobs", json={**body, "seed": 2}).status_code == 202
        refused = client.post("/v1/jobs", json={**body, "seed": 3})
        assert refused.status_code == 429, refused.text
        assert refused.json()["error"] == "too_many_requests"
        assert "PERSONA_MAX_ACTIVE_JOBS_PER_ACCOUNT" in refused.json()["detail"]
        # A replay names the existing job, quota or not.
        again = client.post("/v1/jobs", json={**body, "seed": 1}, headers={"Idempotency-Key": "a"})
        assert again.status_code == 200 and again.json()["id"] == first.json()["id"]
        assert client.get("/v1/jobs").json()["count"] == 2
