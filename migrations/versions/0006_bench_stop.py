"""Bench-level stop: an operator's request to bring a bench to a safe stop, and its evidence.

* ``benches.stop_requests`` (counted by the API) and ``benches.stops_served`` (the count the
  bench's worker has carried out): a stop is pending while the first is larger; who asked, when
  and why (``stop_requested_at``, ``stop_requested_by``, ``stop_request_reason``). A counter, not
  a time: no clock of another host is compared.
* ``bench_leases.stop_sample`` / ``stop_sample_t_s``: the sample read after the last safe stop
  (the bench at rest), kept apart from ``last_sample``, which the heartbeat moves on.
* ``runs.progress_thermal``: a thermal hold's progress (temperature, gradient, prediction, ETA to
  equilibrium; ``service.engine.thermal.ThermalProgress``), null outside one.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # in place (SQLite: never recreate a table)
    with op.batch_alter_table("benches", recreate="never") as batch:
        batch.add_column(
            sa.Column("stop_requests", sa.Integer(), nullable=False, server_default="0")
        )
        batch.add_column(
            sa.Column("stops_served", sa.Integer(), nullable=False, server_default="0")
        )
        batch.add_column(sa.Column("stop_requested_at", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("stop_requested_by", sa.String(length=200), nullable=True))
        batch.add_column(sa.Column("stop_request_reason", sa.Text(), nullable=True))
    with op.batch_alter_table("bench_leases", recreate="never") as batch:
        batch.add_column(sa.Column("stop_sample", sa.JSON(), nullable=True))
        batch.add_column(sa.Column("stop_sample_t_s", sa.Double(), nullable=True))
    with op.batch_alter_table("runs", recreate="never") as batch:
        batch.add_column(sa.Column("progress_thermal", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("runs", recreate="never") as batch:
        batch.drop_column("progress_thermal")
    with op.batch_alter_table("bench_leases", recreate="never") as batch:
        batch.drop_column("stop_sample_t_s")
        batch.drop_column("stop_sample")
    with op.batch_alter_table("benches", recreate="never") as batch:
        batch.drop_column("stop_request_reason")
        batch.drop_column("stop_requested_by")
        batch.drop_column("stop_requested_at")
        batch.drop_column("stops_served")
        batch.drop_column("stop_requests")
