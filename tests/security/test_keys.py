"""Finding 6 (accounts and keys) of the hardening review: no route revoked a key, and an old
admin key still worked after restarting with a new ``PERSONA_ADMIN_KEY``.

Reproduced first against the service as it was (the old admin key answered 200 after the
restart; ``/v1/me/keys`` and ``DELETE /v1/keys/{id}`` were 404), these check through the real
service that keys are listed, rotated and revoked (401 on the next request), and that the
environment's admin key is the only admin key once set.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import httpx
import pytest
import sqlalchemy as sa
from typer.testing import CliRunner

from tests.conftest import RunningService, start_service

NO_JOBS = {"PERSONA_EXECUTOR": "none"}


def _me(url: str, key: str) -> httpx.Response:
    return httpx.get(f"{url}/v1/me", headers={"Authorization": f"Bearer {key}"}, timeout=30)


def _restart(data: Path, admin_key: str | None) -> RunningService:
    return start_service(data, env=NO_JOBS, admin_key=admin_key)


def test_a_new_admin_key_in_the_environment_locks_the_old_one_out(tmp_path: Path) -> None:
    data = tmp_path / "data"
    first = _restart(data, "pk_old_admin_key_0123456789")
    try:
        with first.client() as admin:
            alice = admin.create_account("alice")
            spare = admin.create_key(admin.me().account.id)  # a second admin key, made by API
        assert _me(first.url, spare.api_key).status_code == 200
    finally:
        first.stop()
    second = _restart(data, "pk_new_admin_key_9876543210")
    try:
        for old in ("pk_old_admin_key_0123456789", spare.api_key):
            refused = _me(second.url, old)
            assert refused.status_code == 401, refused.text
            assert refused.json()["error"] == "unauthorized"
        assert _me(second.url, "pk_new_admin_key_9876543210").json()["account"]["is_admin"]
        # Other accounts' keys are not admin keys: they keep working.
        assert _me(second.url, alice.api_key).status_code == 200
        with second.client("pk_new_admin_key_9876543210") as admin:
            keys = admin.list_keys(admin.me().account.id).data
        assert {(k.prefix, k.revoked) for k in keys} == {
            ("pk_new_adm", False),
            ("pk_old_adm", True),
            (spare.api_key[:10], True),
        }
        assert all(k.revoked_at is not None for k in keys if k.revoked)
    finally:
        second.stop()


def test_a_generated_admin_key_stops_working_once_the_environment_names_one(
    tmp_path: Path,
) -> None:
    data = tmp_path / "data"
    first = _restart(data, None)
    try:
        generated = (data / "admin.key").read_text().strip()
        assert _me(first.url, generated).status_code == 200
    finally:
        first.stop()
    second = _restart(data, "pk_env_admin_key_0123456789")
    try:
        assert _me(second.url, generated).status_code == 401
        # The stale file is gone, so local commands do not send a dead key.
        assert not (data / "admin.key").exists()
    finally:
        second.stop()


def test_rotation_through_the_client_cli_and_async_client(service: RunningService) -> None:
    from persona_client import AsyncClient, AuthenticationError, Client, NotFoundError

    from service.cli import app

    with service.client() as admin:
        old_key = admin.create_account("rotator").api_key
    runner = CliRunner()

    def cli(key: str, *args: str) -> str:
        result = runner.invoke(app, ["--url", service.url, "--api-key", key, "keys", *args])
        assert result.exit_code == 0, result.output
        return result.stdout

    listed = json.loads(cli(old_key, "list", "--json"))
    assert listed["count"] == 1 and old_key not in json.dumps(listed)
    old_id = listed["data"][0]["id"]
    new_key = json.loads(cli(old_key, "create", "--json"))["api_key"]
    cli(new_key, "revoke", old_id)
    with Client(service.url, api_key=old_key) as stale, pytest.raises(AuthenticationError):
        stale.me()
    with Client(service.url, api_key=new_key) as fresh:
        keys = fresh.list_keys().data
        assert [(k.id == old_id, k.revoked) for k in keys] == [(True, True), (False, False)]
        assert fresh.me().account.name == "rotator"

    async def rotate_again() -> str:
        async with AsyncClient(service.url, api_key=new_key) as client:
            created = await client.create_key()
            current = [k for k in (await client.list_keys()).data if not k.revoked]
            for key in current:
                if key.id != created.id:
                    await client.revoke_key(key.id)
            return created.api_key

    newest = asyncio.run(rotate_again())
    assert _me(service.url, new_key).status_code == 401
    assert _me(service.url, newest).status_code == 200
    # Someone else's key, by id: not found, and untouched.
    with service.client() as admin:
        admin_key_id = admin.list_keys().data[0].id
    with Client(service.url, api_key=newest) as client, pytest.raises(NotFoundError):
        client.revoke_key(admin_key_id)
    assert _me(service.url, service.admin_key).status_code == 200


def test_the_migration_upgrades_an_existing_database(tmp_path: Path) -> None:
    """0003 adds ``api_keys.revoked_at`` to a database made by 0002, keeping every row."""
    from alembic import command
    from alembic.config import Config

    from service.storage import db as storage_db

    url = f"sqlite:///{tmp_path / 'old.db'}"
    config = Config()
    config.set_main_option("script_location", str(storage_db.MIGRATIONS_DIR))
    config.set_main_option("sqlalchemy.url", url)
    command.upgrade(config, "0002")
    engine = sa.create_engine(url)
    with engine.begin() as conn:
        conn.execute(
            sa.text(
                "INSERT INTO accounts (id, name, is_admin, created_at) "
                "VALUES ('acc_1', 'old', 0, '2026-01-01 00:00:00')"
            )
        )
        for key_id, revoked in (("key_live", 0), ("key_dead", 1)):
            conn.execute(
                sa.text(
                    "INSERT INTO api_keys (id, account_id, key_hash, prefix, created_at, revoked)"
                    " VALUES (:id, 'acc_1', :hash, 'pk_x', '2026-01-01 00:00:00', :revoked)"
                ),
                {"id": key_id, "hash": key_id * 4, "revoked": revoked},
            )
    storage_db.migrate(url)
    with engine.connect() as conn:
        rows = dict(conn.execute(sa.text("SELECT id, revoked_at FROM api_keys")).all())
    engine.dispose()
    assert rows["key_live"] is None and rows["key_dead"] is not None


@pytest.mark.parametrize("cache_s", ["0", "3"])
def test_a_key_revoked_by_another_process_stops_within_the_cache_lifetime(
    tmp_path: Path, cache_s: str
) -> None:
    """Another API process on the same database revokes a key (here: the row written
    directly): this process answers 401 once ``PERSONA_AUTH_CACHE_S`` has passed, at once
    with 0."""
    import time

    running = start_service(tmp_path / "data", env={**NO_JOBS, "PERSONA_AUTH_CACHE_S": cache_s})
    try:
        with running.client() as admin:
            key = admin.create_account("elsewhere").api_key
        # Remembered from a moment after this on (unless 0), so until at least ttl after it.
        remembered_from = time.monotonic()
        assert _me(running.url, key).status_code == 200
        engine = sa.create_engine(f"sqlite:///{running.data_dir / 'persona.db'}")
        with engine.begin() as conn:
            conn.execute(
                sa.text("UPDATE api_keys SET revoked = 1 WHERE prefix = :p"), {"p": key[:10]}
            )
        engine.dispose()
        ttl = float(cache_s)
        first = _me(running.url, key).status_code
        if ttl == 0:
            assert first == 401
        elif time.monotonic() - remembered_from < ttl:
            assert first == 200  # still remembered: the lookup was skipped
        deadline = time.monotonic() + ttl + 30  # bounded wait, by condition
        while _me(running.url, key).status_code != 401:
            assert time.monotonic() < deadline, "the revoked key kept working"
            time.sleep(0.1)
        assert time.monotonic() - remembered_from >= ttl
        assert _me(running.url, running.admin_key).status_code == 200
    finally:
        running.stop()
