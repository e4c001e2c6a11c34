"""``runs.sequence_name``: the name the API lists a run by, without loading its documents (the
document, the plan and the bench snapshot are deferred: a plan is about 1 kB per point).

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_runs = sa.table(
    "runs",
    sa.column("id", sa.Integer()),
    sa.column("sequence_name", sa.String()),
    sa.column("sequence_snapshot", sa.JSON()),
)


def upgrade() -> None:
    bind = op.get_bind()
    # never recreate runs on SQLite: the old table's drop would cascade to its points and events
    with op.batch_alter_table("runs", recreate="never") as batch:
        batch.add_column(sa.Column("sequence_name", sa.String(length=200), nullable=True))
    rows = bind.execute(sa.select(_runs.c.id, _runs.c.sequence_snapshot)).all()
    for run_id, snapshot in rows:
        name = snapshot.get("name") if isinstance(snapshot, dict) else None
        if name is not None:
            value = str(name)[:200]
            bind.execute(sa.update(_runs).where(_runs.c.id == run_id).values(sequence_name=value))


def downgrade() -> None:
    with op.batch_alter_table("runs", recreate="never") as batch:
        batch.drop_column("sequence_name")
