"""Approval gate: sequence reviews, released reports, the bench's approval policy, the engineer.

* ``benches.approval_required`` (false for every existing bench: nothing changes until an admin
  sets it): a run starts on such a bench only with a sequence version an engineer approved;
* ``sequence_approvals``: one review per sequence version (submitted, approved, rejected) with
  the content hash of the body reviewed; an approved row is frozen (a trigger refuses UPDATE and
  DELETE of it);
* ``run_releases``: a run's released report (approver, role, time, SHA-256 of the run's canonical
  JSON record), append-only; triggers refuse any INSERT, UPDATE or DELETE of a released run's
  points, traces and events and any UPDATE or DELETE of its run row (``service.store.released``
  refuses the same in Python first, with the run's release in the message);
* ``api_tokens.role`` may be ``engineer`` (approves sequences and releases reports); a downgrade
  deletes the engineer tokens (the old CHECK constraint has no room for them).

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0009"
down_revision: str | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

#: what the triggers answer a change of a released run with
RELEASED = "run is released: its results and record cannot change"
FROZEN = "an approved sequence version is frozen"
APPEND_ONLY = "run releases are append-only"

_ROLES_BEFORE = "role IN ('viewer', 'operator', 'admin')"
_ROLES_AFTER = "role IN ('viewer', 'operator', 'admin', 'engineer')"

#: (table, events, the column naming the run) of the guarded results
_GUARDED = [
    ("points", ("INSERT", "UPDATE", "DELETE"), "run_id"),
    ("traces", ("INSERT", "UPDATE", "DELETE"), "run_id"),
    ("events", ("INSERT", "UPDATE", "DELETE"), "run_id"),
    ("runs", ("UPDATE", "DELETE"), "id"),
]


def _sqlite_up() -> list[str]:
    out: list[str] = []
    for table, events, column in _GUARDED:
        for event in events:
            row = "NEW" if event == "INSERT" else "OLD"
            out.append(
                f"CREATE TRIGGER {table}_released_{event.lower()} BEFORE {event} ON {table} "
                f"WHEN EXISTS (SELECT 1 FROM run_releases WHERE run_id = {row}.{column}) "
                f"BEGIN SELECT RAISE(ABORT, '{RELEASED}: {event} on {table} refused'); END"
            )
    out += [
        "CREATE TRIGGER sequence_approvals_frozen_update BEFORE UPDATE ON sequence_approvals "
        f"WHEN OLD.state = 'approved' BEGIN SELECT RAISE(ABORT, '{FROZEN}: UPDATE refused'); END",
        "CREATE TRIGGER sequence_approvals_frozen_delete BEFORE DELETE ON sequence_approvals "
        f"WHEN OLD.state = 'approved' BEGIN SELECT RAISE(ABORT, '{FROZEN}: DELETE refused'); END",
        "CREATE TRIGGER run_releases_no_update BEFORE UPDATE ON run_releases "
        f"BEGIN SELECT RAISE(ABORT, '{APPEND_ONLY}: UPDATE refused'); END",
        "CREATE TRIGGER run_releases_no_delete BEFORE DELETE ON run_releases "
        f"BEGIN SELECT RAISE(ABORT, '{APPEND_ONLY}: DELETE refused'); END",
    ]
    return out


def _sqlite_down() -> list[str]:
    names = [f"{t}_released_{e.lower()}" for t, events, _ in _GUARDED for e in events]
    names += [
        "sequence_approvals_frozen_update",
        "sequence_approvals_frozen_delete",
        "run_releases_no_update",
        "run_releases_no_delete",
    ]
    return [f"DROP TRIGGER IF EXISTS {n}" for n in names]


def _postgres_guard(function: str, column: str) -> str:
    """A trigger function refusing a change of a released run's rows (``column``: the run id)."""
    row = "NEW" if column == "run_id" else "OLD"  # only children are inserted under a run
    return f"""
        CREATE FUNCTION {function}() RETURNS trigger LANGUAGE plpgsql AS $$
        DECLARE
            rid integer;
        BEGIN
            IF TG_OP = 'INSERT' THEN rid := {row}.{column}; ELSE rid := OLD.{column}; END IF;
            IF EXISTS (SELECT 1 FROM run_releases WHERE run_id = rid) THEN
                RAISE EXCEPTION '{RELEASED}: % on % of run % refused', TG_OP, TG_TABLE_NAME, rid
                    USING ERRCODE = 'insufficient_privilege';
            END IF;
            IF TG_OP = 'DELETE' THEN RETURN OLD; END IF;
            RETURN NEW;
        END
        $$
        """


def _guard_function(column: str) -> str:
    return "run_released_guard" if column == "id" else "run_result_released_guard"


def _postgres_up() -> list[str]:
    out = [
        _postgres_guard(_guard_function("id"), "id"),
        _postgres_guard(_guard_function("run_id"), "run_id"),
        f"""
        CREATE FUNCTION sequence_approval_frozen() RETURNS trigger LANGUAGE plpgsql AS $$
        BEGIN
            IF OLD.state = 'approved' THEN
                RAISE EXCEPTION '{FROZEN}: % refused', TG_OP
                    USING ERRCODE = 'insufficient_privilege';
            END IF;
            IF TG_OP = 'DELETE' THEN RETURN OLD; END IF;
            RETURN NEW;
        END
        $$
        """,
        f"""
        CREATE FUNCTION run_release_append_only() RETURNS trigger LANGUAGE plpgsql AS $$
        BEGIN
            RAISE EXCEPTION '{APPEND_ONLY}: % refused', TG_OP
                USING ERRCODE = 'insufficient_privilege';
        END
        $$
        """,
    ]
    for table, events, column in _GUARDED:
        out.append(
            f"CREATE TRIGGER {table}_released BEFORE {' OR '.join(events)} ON {table} "
            f"FOR EACH ROW EXECUTE FUNCTION {_guard_function(column)}()"
        )
    out += [
        "CREATE TRIGGER sequence_approvals_frozen BEFORE UPDATE OR DELETE ON sequence_approvals "
        "FOR EACH ROW EXECUTE FUNCTION sequence_approval_frozen()",
        "CREATE TRIGGER run_releases_append_only BEFORE UPDATE OR DELETE ON run_releases "
        "FOR EACH ROW EXECUTE FUNCTION run_release_append_only()",
        "CREATE TRIGGER run_releases_no_truncate BEFORE TRUNCATE ON run_releases "
        "FOR EACH STATEMENT EXECUTE FUNCTION run_release_append_only()",
    ]
    return out


def _postgres_down() -> list[str]:
    out = [f"DROP TRIGGER IF EXISTS {t}_released ON {t}" for t, _, _ in _GUARDED]
    out += [
        "DROP TRIGGER IF EXISTS sequence_approvals_frozen ON sequence_approvals",
        "DROP TRIGGER IF EXISTS run_releases_append_only ON run_releases",
        "DROP TRIGGER IF EXISTS run_releases_no_truncate ON run_releases",
        "DROP FUNCTION IF EXISTS run_released_guard()",
        "DROP FUNCTION IF EXISTS run_result_released_guard()",
        "DROP FUNCTION IF EXISTS sequence_approval_frozen()",
        "DROP FUNCTION IF EXISTS run_release_append_only()",
    ]
    return out


def _roles(condition: str) -> None:
    if op.get_bind().dialect.name == "postgresql":
        op.drop_constraint(op.f("ck_api_tokens_role"), "api_tokens", type_="check")
        op.create_check_constraint(op.f("ck_api_tokens_role"), "api_tokens", condition)
        return
    # SQLite cannot alter a CHECK constraint: the table is copied (it has no trigger to lose)
    with op.batch_alter_table("api_tokens", recreate="always") as batch:
        batch.drop_constraint(op.f("ck_api_tokens_role"), type_="check")
        batch.create_check_constraint(op.f("ck_api_tokens_role"), condition)


def upgrade() -> None:
    with op.batch_alter_table("benches", recreate="never") as batch:
        batch.add_column(
            sa.Column("approval_required", sa.Boolean(), nullable=False, server_default=sa.false())
        )
    op.create_table(
        "sequence_approvals",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("sequence_id", sa.Integer(), nullable=False),
        sa.Column("content_hash", sa.String(length=64), nullable=False),
        sa.Column("state", sa.String(length=16), nullable=False),
        sa.Column("submitted_by", sa.String(length=200), nullable=True),
        sa.Column("submitted_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("submit_note", sa.Text(), nullable=True),
        sa.Column("reviewed_by", sa.String(length=200), nullable=True),
        sa.Column("reviewed_role", sa.String(length=16), nullable=True),
        sa.Column("reviewed_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("review_note", sa.Text(), nullable=True),
        sa.CheckConstraint(
            "state IN ('submitted', 'approved', 'rejected')",
            name=op.f("ck_sequence_approvals_state"),
        ),
        sa.ForeignKeyConstraint(
            ["sequence_id"],
            ["sequences.id"],
            name=op.f("fk_sequence_approvals_sequence_id_sequences"),
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_sequence_approvals")),
        sa.UniqueConstraint("sequence_id", name=op.f("uq_sequence_approvals_sequence_id")),
    )
    op.create_table(
        "run_releases",
        sa.Column("run_id", sa.Integer(), nullable=False),
        sa.Column("approver", sa.String(length=200), nullable=False),
        sa.Column("role", sa.String(length=16), nullable=False),
        sa.Column("released_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("record_sha256", sa.String(length=64), nullable=False),
        sa.Column("note", sa.Text(), nullable=True),
        sa.ForeignKeyConstraint(["run_id"], ["runs.id"], name=op.f("fk_run_releases_run_id_runs")),
        sa.PrimaryKeyConstraint("run_id", name=op.f("pk_run_releases")),
    )
    _roles(_ROLES_AFTER)
    postgres = op.get_bind().dialect.name == "postgresql"
    for statement in _postgres_up() if postgres else _sqlite_up():
        op.execute(statement)


def downgrade() -> None:
    postgres = op.get_bind().dialect.name == "postgresql"
    for statement in _postgres_down() if postgres else _sqlite_down():
        op.execute(statement)
    op.execute("DELETE FROM api_tokens WHERE role = 'engineer'")
    _roles(_ROLES_BEFORE)
    op.drop_table("run_releases")
    op.drop_table("sequence_approvals")
    with op.batch_alter_table("benches", recreate="never") as batch:
        batch.drop_column("approval_required")
