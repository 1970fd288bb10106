"""Migration 0005 adds population models: one per job, owned by an account, and reversible."""

from __future__ import annotations

from pathlib import Path

import pytest
import sqlalchemy as sa
from alembic import command

from service.storage import db
from tests.unit.storage.test_migration_0004 import _config, _insert


def _population(
    conn: sa.Connection, population_id: str, job_id: str | None, account_id: str = "acc_a"
) -> None:
    _insert(
        conn,
        "population_models",
        id=population_id,
        account_id=account_id,
        job_id=job_id,
        name="fleet",
        drivers=5,
        samples=7,
        sha256="1" * 64,
        meta='{"driver_ids": []}',
        created_at="2026-01-02 00:00:00",
    )


def test_population_models_come_and_go(tmp_path: Path, database_url: str | None) -> None:
    url = database_url or f"sqlite:///{tmp_path / 'old.db'}"
    command.upgrade(_config(url), "0004")
    engine = db.make_engine(url)
    with engine.begin() as conn:
        assert "population_models" not in sa.inspect(conn).get_table_names()
        _insert(conn, "accounts", id="acc_a", name="a", is_admin=False, created_at="2026-01-01")
    command.upgrade(_config(url), "head")
    with engine.begin() as conn:
        _population(conn, "pop_1", "job_1")
    with pytest.raises(sa.exc.IntegrityError), engine.begin() as conn:
        _population(conn, "pop_2", "job_1")  # a job makes one population model
    with pytest.raises(sa.exc.IntegrityError), engine.begin() as conn:
        _population(conn, "pop_3", None, account_id="acc_nobody")  # no such account
    with engine.begin() as conn:
        assert conn.execute(sa.text("SELECT id FROM population_models")).scalars().all() == [
            "pop_1"
        ]
    command.downgrade(_config(url), "0004")
    with engine.begin() as conn:
        assert "population_models" not in sa.inspect(conn).get_table_names()
        assert conn.execute(sa.text("SELECT id FROM accounts")).scalars().all() == ["acc_a"]
    command.upgrade(_config(url), "head")
    engine.dispose()
