"""Calibration records: the sensors of each bench with their certificates and due dates
(``service.store.sensors``). A point's uncertainty (``*_u95``, ``evidence.uncertainty``) lives in
``points.record`` (JSON, the one point definition): no column for it.

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "sensors",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("bench_id", sa.String(length=64), nullable=False),
        sa.Column("channel", sa.String(length=32), nullable=False),
        sa.Column("model", sa.String(length=200), nullable=False),
        sa.Column("serial", sa.String(length=200), nullable=False),
        sa.Column("certificate", sa.String(length=300), nullable=False),
        sa.Column("calibrated_on", sa.Date(), nullable=False),
        sa.Column("due_on", sa.Date(), nullable=False),
        sa.Column("terms", sa.JSON(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("created_by", sa.String(length=200), nullable=True),
        sa.Column("retired_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint(
            "channel IN ('torque_nm', 'speed_rpm', 'dc_voltage_v', 'dc_current_a')",
            name=op.f("ck_sensors_channel"),
        ),
        sa.CheckConstraint(
            "due_on > calibrated_on", name=op.f("ck_sensors_due_after_calibration")
        ),
        sa.ForeignKeyConstraint(
            ["bench_id"], ["benches.id"], name=op.f("fk_sensors_bench_id_benches")
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_sensors")),
    )
    op.create_index(
        op.f("ix_sensors_bench_id_channel"), "sensors", ["bench_id", "channel"], unique=False
    )


def downgrade() -> None:
    op.drop_index(op.f("ix_sensors_bench_id_channel"), table_name="sensors")
    op.drop_table("sensors")
