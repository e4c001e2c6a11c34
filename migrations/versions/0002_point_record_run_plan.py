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

_OPEN_STATES = ("queued", "running", "paused", "interrupted")


#: the columns of 0001's points table that the record replaces: (name, type, nullable)
_OLD_COLUMNS: tuple[tuple[str, Any, bool], ...] = (
    ("kind", sa.String(length=32), False),
    ("label", sa.String(length=200), False),
    ("speed_target_rpm", sa.Double(), True),
    ("torque_target_nm", sa.Double(), True),
    ("quadrant", sa.String(length=16), True),
    ("stats", sa.JSON(), False),
    ("p_mech_w", sa.Double(), True),
    ("p_elec_w", sa.Double(), True),
    ("efficiency", sa.Double(), True),
    ("steady", sa.Boolean(), False),
    ("settle_s", sa.Double(), True),
    ("measure_s", sa.Double(), True),
    ("t_start_s", sa.Double(), True),
    ("t_end_s", sa.Double(), True),
    ("evidence", sa.JSON(), False),
)


def _points(*names: str) -> sa.TableClause:
    types = {name: kind for name, kind, _ in _OLD_COLUMNS}
    columns = [sa.column("id", sa.Integer()), sa.column("point_index", sa.Integer())]
    columns += [sa.column("record", sa.JSON())] if "record" in names else []
    columns += [sa.column(n, types[n]) for n in names if n != "record"]
    return sa.table("points", *columns)


def upgrade() -> None:
    bind = op.get_bind()
    with op.batch_alter_table("points") as batch:
        batch.add_column(sa.Column("record", sa.JSON(), nullable=True))
    old = _points(*(name for name, _, _ in _OLD_COLUMNS))
    new = _points("record")
    for row in bind.execute(sa.select(old)).mappings().all():
        record: dict[str, Any] = {"index": row["point_index"]}
        record.update({name: row[name] for name, _, _ in _OLD_COLUMNS})
        record["steady"] = bool(record["steady"])
        bind.execute(sa.update(new).where(new.c.id == row["id"]).values(record=record))
    with op.batch_alter_table("points") as batch:
        batch.alter_column("record", existing_type=sa.JSON(), nullable=False)
        for name, _, _ in _OLD_COLUMNS:
            batch.drop_column(name)
    with op.batch_alter_table("runs", recreate="never") as batch:  # see downgrade()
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
    """Back to 0001's columns; the fields a record has beyond them are dropped, and so are the
    runs' plans (0001's worker compiles the document again)."""
    bind = op.get_bind()
    # never recreate runs on SQLite: dropping the old table would cascade to every point, event
    # and trace (foreign keys are on); SQLite >= 3.35 drops a plain column in place
    with op.batch_alter_table("runs", recreate="never") as batch:
        batch.drop_column("request_reason")
        batch.drop_column("plan")
    with op.batch_alter_table("points") as batch:
        for name, kind, _ in _OLD_COLUMNS:
            batch.add_column(sa.Column(name, kind, nullable=True))
    full = _points("record", *(name for name, _, _ in _OLD_COLUMNS))
    for row in bind.execute(sa.select(full.c.id, full.c.record)).mappings().all():
        rec = row["record"] or {}
        values = {name: rec.get(name) for name, _, _ in _OLD_COLUMNS}
        values["stats"] = values["stats"] or {}
        values["evidence"] = values["evidence"] or {}
        values["steady"] = bool(values["steady"])
        bind.execute(sa.update(full).where(full.c.id == row["id"]).values(**values))
    with op.batch_alter_table("points") as batch:
        for name, kind, nullable in _OLD_COLUMNS:
            if not nullable:
                batch.alter_column(name, existing_type=kind, nullable=False)
        batch.drop_column("record")
