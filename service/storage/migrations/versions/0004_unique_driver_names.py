"""drivers: names unique per account

Revision ID: 0004
Revises: 0003
Create Date: 2027-01-20

Older databases may hold several drivers of one name in an account. They are renamed
deterministically before the unique index is created: per (account, name), the oldest
driver (then the smallest id) keeps the name, the others become "name (2)", "name (3)", ...
skipping any name the account already uses. Nothing else changes (ids, demonstrations and
controllers stay as they are).
"""

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

NAME_LENGTH = 200  # drivers.name is VARCHAR(200)


def _suffixed(name: str, number: int) -> str:
    suffix = f" ({number})"
    return name[: NAME_LENGTH - len(suffix)] + suffix


def rename_duplicates(connection: sa.Connection) -> list[tuple[str, str, str]]:
    """Give every driver but the first of each (account, name) a free suffixed name;
    returns (driver id, old name, new name) for each rename."""
    rows = connection.execute(
        sa.text("SELECT id, account_id, name FROM drivers ORDER BY account_id, created_at, id")
    ).all()
    used: dict[str, set[str]] = {}
    for _, account_id, name in rows:
        used.setdefault(account_id, set()).add(name)
    seen: set[tuple[str, str]] = set()
    renamed = []
    for driver_id, account_id, name in rows:
        if (account_id, name) not in seen:
            seen.add((account_id, name))
            continue
        number = 2
        while _suffixed(name, number) in used[account_id]:
            number += 1
        new_name = _suffixed(name, number)
        used[account_id].add(new_name)
        renamed.append((driver_id, name, new_name))
    for driver_id, _, new_name in renamed:
        connection.execute(
            sa.text("UPDATE drivers SET name = :name WHERE id = :id"),
            {"name": new_name, "id": driver_id},
        )
    return renamed


def upgrade() -> None:
    rename_duplicates(op.get_bind())
    # An index, not a table constraint: on SQLite a constraint means rebuilding the table,
    # and dropping the old one with foreign keys on would cascade into its demonstrations.
    op.create_index("uq_drivers_account_id_name", "drivers", ["account_id", "name"], unique=True)


def downgrade() -> None:
    op.drop_index("uq_drivers_account_id_name", table_name="drivers")
