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
