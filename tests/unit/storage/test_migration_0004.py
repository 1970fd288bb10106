"""Migration 0004 makes driver names unique per account, renaming older duplicates."""

from __future__ import annotations

from pathlib import Path

import pytest
import sqlalchemy as sa
from alembic import command
from alembic.config import Config

from service.storage import db


def _config(url: str) -> Config:
    config = Config()
    config.set_main_option("script_location", str(db.MIGRATIONS_DIR))
    config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return config


def _insert(conn: sa.Connection, table: str, **values: object) -> None:
    names = ", ".join(values)
    marks = ", ".join(f":{k}" for k in values)
    conn.execute(sa.text(f"INSERT INTO {table} ({names}) VALUES ({marks})"), values)


def test_duplicates_are_renamed_and_nothing_is_lost(tmp_path: Path, database_url: str | None):
    url = database_url or f"sqlite:///{tmp_path / 'old.db'}"
    command.upgrade(_config(url), "0003")
    engine = db.make_engine(url)
    with engine.begin() as conn:
        for account in ("acc_a", "acc_b"):
            _insert(
                conn,
                "accounts",
                id=account,
                name=account,
                is_admin=False,
                created_at="2026-01-01 00:00:00",
            )
        rows = [  # (id, account, name, created): alice three times in acc_a, once in acc_b
            ("drv_1", "acc_a", "alice", "2026-01-01 00:00:01"),
            ("drv_2", "acc_a", "alice", "2026-01-01 00:00:02"),
            ("drv_0", "acc_a", "alice", "2026-01-01 00:00:03"),
            ("drv_3", "acc_a", "alice (2)", "2026-01-01 00:00:04"),  # the suffix is taken
            ("drv_4", "acc_b", "alice", "2026-01-01 00:00:05"),
        ]
        for driver_id, account, name, created in rows:
            _insert(
                conn,
                "drivers",
                id=driver_id,
                account_id=account,
                name=name,
                description="",
                created_at=created,
            )
        _insert(
            conn,
            "demonstrations",
            id="dem_1",
            account_id="acc_a",
            driver_id="drv_2",
            name="",
            source="upload",
            sha256="0" * 64,
            rows=1,
            dt=0.1,
            duration_s=0.0,
            columns="[]",
            stats="{}",
            meta="{}",
            created_at="2026-01-01 00:00:06",
        )
    command.upgrade(_config(url), "head")
    with engine.begin() as conn:
        names = dict(conn.execute(sa.text("SELECT id, name FROM drivers")).all())
        demos = conn.execute(sa.text("SELECT driver_id FROM demonstrations")).scalars().all()
        assert names == {
            "drv_1": "alice",  # the oldest keeps its name
            "drv_2": "alice (3)",
            "drv_0": "alice (4)",
            "drv_3": "alice (2)",
            "drv_4": "alice",  # another account's driver is not a duplicate
        }
        assert demos == ["drv_2"]  # no cascade: the renamed driver keeps its data
        with pytest.raises(sa.exc.IntegrityError):
            _insert(
                conn,
                "drivers",
                id="drv_5",
                account_id="acc_a",
                name="alice",
                description="",
                created_at="2026-01-02 00:00:00",
            )
    engine.dispose()
