"""population_models: the population models an account trained (issue 18)

Revision ID: 0005
Revises: 0004
Create Date: 2027-02-01
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "population_models",
        sa.Column("id", sa.String(length=40), nullable=False),
        sa.Column("account_id", sa.String(length=40), nullable=False),
        sa.Column("job_id", sa.String(length=40), nullable=True),
        sa.Column("name", sa.String(length=200), nullable=False),
        sa.Column("drivers", sa.Integer(), nullable=False),
        sa.Column("samples", sa.Integer(), nullable=False),
        sa.Column("sha256", sa.String(length=64), nullable=False),
        sa.Column("meta", sa.JSON(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["account_id"], ["accounts.id"], ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id"),
        sa.UniqueConstraint("job_id"),
    )
    with op.batch_alter_table("population_models", schema=None) as batch_op:
        batch_op.create_index(
            batch_op.f("ix_population_models_account_id"), ["account_id"], unique=False
        )


def downgrade() -> None:
    with op.batch_alter_table("population_models", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_population_models_account_id"))
    op.drop_table("population_models")
