"""jobs: worker identity and a claim index

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-12
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        # Which process runs the attempt: lets an operator (or a test) find and kill it.
        batch.add_column(sa.Column("worker_host", sa.String(length=200), nullable=True))
        batch.add_column(sa.Column("worker_pid", sa.Integer(), nullable=True))
        # The claim query scans queued jobs oldest first.
        batch.create_index("ix_jobs_status_created_at", ["status", "created_at"])


def downgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.drop_index("ix_jobs_status_created_at")
        batch.drop_column("worker_pid")
        batch.drop_column("worker_host")
