"""``bench_leases``: who owns a bench now (host, pid, since), its heartbeat and what it sees.

The lease is a PostgreSQL session advisory lock or an OS file lock beside a SQLite file; this
table is what the holder says about itself (``service.worker.lease``).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "bench_leases",
        sa.Column("bench_id", sa.String(length=64), nullable=False),
        sa.Column("token", sa.String(length=32), nullable=False),
        sa.Column("holder_host", sa.String(length=255), nullable=False),
        sa.Column("holder_pid", sa.Integer(), nullable=False),
        sa.Column("since", sa.DateTime(timezone=True), nullable=False),
        sa.Column("heartbeat_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("released_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("state", sa.String(length=16), nullable=False),
        sa.Column("run_id", sa.Integer(), nullable=True),
        sa.Column("last_sample", sa.JSON(), nullable=True),
        sa.Column("last_sample_t_s", sa.Double(), nullable=True),
        sa.Column("stopped_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("stop_reason", sa.Text(), nullable=True),
        sa.ForeignKeyConstraint(
            ["bench_id"], ["benches.id"], name=op.f("fk_bench_leases_bench_id_benches")
        ),
        sa.PrimaryKeyConstraint("bench_id", name=op.f("pk_bench_leases")),
    )


def downgrade() -> None:
    op.drop_table("bench_leases")
