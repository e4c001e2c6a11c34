"""A point is stored as its record (one JSON column, the engine's one definition); a run keeps
the plan it was compiled to.

* ``points``: the columns kind .. evidence become ``record`` (``PointRecord.to_json()``);
  ``point_index`` stays a column (a point is stored once per run).
* ``runs.request_reason``: the operator's words with a pending request (the run's reason when
  it takes effect, whichever process executes it).
* ``runs.plan``: the compiled plan the worker executes (``sequences.plan_to_json``). Runs that
  can still execute (queued, running, paused, interrupted) get theirs compiled here from the
  stored document against the ratings in their bench snapshot; a document that no longer
  compiles is left without a plan and the worker fails the run with the reason.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-15
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

log = logging.getLogger("alembic.runtime.migration")

_POINT_COLUMNS = (
    "kind",
    "label",
    "speed_target_rpm",
    "torque_target_nm",
    "quadrant",
    "stats",
    "p_mech_w",
    "p_elec_w",
    "efficiency",
    "steady",
    "settle_s",
    "measure_s",
    "t_start_s",
    "t_end_s",
    "evidence",
)
_OPEN_STATES = ("queued", "running", "paused", "interrupted")


def upgrade() -> None:
    bind = op.get_bind()
    with op.batch_alter_table("points") as batch:
        batch.add_column(sa.Column("record", sa.JSON(), nullable=True))
    points = sa.table(
        "points",
        sa.column("id", sa.Integer()),
        sa.column("point_index", sa.Integer()),
        sa.column("record", sa.JSON()),
    )
    old = sa.table(
        "points",
        sa.column("id", sa.Integer()),
        sa.column("point_index", sa.Integer()),
        sa.column("kind", sa.String()),
        sa.column("label", sa.String()),
        sa.column("speed_target_rpm", sa.Double()),
        sa.column("torque_target_nm", sa.Double()),
        sa.column("quadrant", sa.String()),
        sa.column("stats", sa.JSON()),
        sa.column("p_mech_w", sa.Double()),
        sa.column("p_elec_w", sa.Double()),
        sa.column("efficiency", sa.Double()),
        sa.column("steady", sa.Boolean()),
        sa.column("settle_s", sa.Double()),
        sa.column("measure_s", sa.Double()),
        sa.column("t_start_s", sa.Double()),
        sa.column("t_end_s", sa.Double()),
        sa.column("evidence", sa.JSON()),
    )
    for row in bind.execute(sa.select(old)).mappings().all():
        record: dict[str, Any] = {"index": row["point_index"]}
        record.update({c: row[c] for c in _POINT_COLUMNS})
        record["steady"] = bool(record["steady"])
        bind.execute(sa.update(points).where(points.c.id == row["id"]).values(record=record))
    with op.batch_alter_table("points") as batch:
        batch.alter_column("record", existing_type=sa.JSON(), nullable=False)
        for c in _POINT_COLUMNS:
            batch.drop_column(c)

    with op.batch_alter_table("runs") as batch:
        batch.add_column(sa.Column("plan", sa.JSON(), nullable=True))
        batch.add_column(sa.Column("request_reason", sa.Text(), nullable=True))
    _compile_open_runs(bind)


def _compile_open_runs(bind: sa.Connection) -> None:
    from types import SimpleNamespace

    from sequences import SequenceError, compile_sequence, parse_sequence, plan_to_json

    runs = sa.table(
        "runs",
        sa.column("id", sa.Integer()),
        sa.column("state", sa.String()),
        sa.column("sequence_snapshot", sa.JSON()),
        sa.column("bench_snapshot", sa.JSON()),
        sa.column("plan", sa.JSON()),
    )
    rows = bind.execute(sa.select(runs).where(runs.c.state.in_(_OPEN_STATES))).mappings().all()
    for row in rows:
        ratings = (row["bench_snapshot"] or {}).get("ratings")
        try:
            if not isinstance(ratings, dict):
                raise ValueError("its bench snapshot has no ratings")
            plan = compile_sequence(
                parse_sequence(row["sequence_snapshot"]), SimpleNamespace(**ratings)
            )
        except (SequenceError, ValueError, TypeError) as exc:
            log.warning("run %s: no plan compiled (%s); it will fail if executed", row["id"], exc)
            continue
        bind.execute(sa.update(runs).where(runs.c.id == row["id"]).values(plan=plan_to_json(plan)))


def downgrade() -> None:
    raise NotImplementedError(
        "0002 cannot be reverted: restore the database from a backup taken before upgrading"
    )
