"""api keys: when a key was revoked

Revision ID: 0003
Revises: 0002
Create Date: 2027-01-10
"""

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("api_keys") as batch:
        batch.add_column(sa.Column("revoked_at", sa.DateTime(timezone=True), nullable=True))
    # Keys revoked before this column existed get the time of the upgrade: the listing then
    # never shows a revoked key without a date.
    op.execute(
        sa.text(
            "UPDATE api_keys SET revoked_at = CURRENT_TIMESTAMP "
            "WHERE revoked AND revoked_at IS NULL"
        )
    )


def downgrade() -> None:
    with op.batch_alter_table("api_keys") as batch:
        batch.drop_column("revoked_at")
