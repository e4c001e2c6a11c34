"""Auth and audit: token expiry, the audit row's target and request id, an append-only audit log.

* ``api_tokens.expires_at`` (null: the token never expires, as every existing token);
* ``audit.target`` (what the action was on) and ``audit.request_id`` (the request's
  ``X-Request-ID``), indexed: the API looks a request's row up before it answers;
* triggers that refuse UPDATE and DELETE on ``audit`` (PostgreSQL: also TRUNCATE), so the
  service's role can only append to it.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

#: what the triggers answer an UPDATE or DELETE with
REFUSAL = "the audit log is append-only"

_POSTGRES_UP = [
    f"""
    CREATE FUNCTION audit_append_only() RETURNS trigger LANGUAGE plpgsql AS $$
    BEGIN
        RAISE EXCEPTION '{REFUSAL}: % refused', TG_OP USING ERRCODE = 'insufficient_privilege';
    END
    $$
    """,
    """
    CREATE TRIGGER audit_append_only BEFORE UPDATE OR DELETE ON audit
    FOR EACH ROW EXECUTE FUNCTION audit_append_only()
    """,
    """
    CREATE TRIGGER audit_no_truncate BEFORE TRUNCATE ON audit
    FOR EACH STATEMENT EXECUTE FUNCTION audit_append_only()
    """,
]
_POSTGRES_DOWN = [
    "DROP TRIGGER IF EXISTS audit_no_truncate ON audit",
    "DROP TRIGGER IF EXISTS audit_append_only ON audit",
    "DROP FUNCTION IF EXISTS audit_append_only()",
]
_SQLITE_UP = [
    f"""
    CREATE TRIGGER audit_no_update BEFORE UPDATE ON audit
    BEGIN SELECT RAISE(ABORT, '{REFUSAL}: UPDATE refused'); END
    """,
    f"""
    CREATE TRIGGER audit_no_delete BEFORE DELETE ON audit
    BEGIN SELECT RAISE(ABORT, '{REFUSAL}: DELETE refused'); END
    """,
]
_SQLITE_DOWN = [
    "DROP TRIGGER IF EXISTS audit_no_delete",
    "DROP TRIGGER IF EXISTS audit_no_update",
]


def _statements(up: bool) -> list[str]:
    if op.get_bind().dialect.name == "postgresql":
        return _POSTGRES_UP if up else _POSTGRES_DOWN
    return _SQLITE_UP if up else _SQLITE_DOWN


def upgrade() -> None:
    # add columns in place (SQLite: never recreate a table, which would lose the triggers)
    with op.batch_alter_table("api_tokens", recreate="never") as batch:
        batch.add_column(sa.Column("expires_at", sa.DateTime(timezone=True), nullable=True))
    with op.batch_alter_table("audit", recreate="never") as batch:
        batch.add_column(sa.Column("target", sa.String(length=300), nullable=True))
        batch.add_column(sa.Column("request_id", sa.String(length=128), nullable=True))
    op.create_index(op.f("ix_audit_request_id"), "audit", ["request_id"], unique=False)
    for statement in _statements(up=True):
        op.execute(statement)


def downgrade() -> None:
    for statement in _statements(up=False):
        op.execute(statement)
    op.drop_index(op.f("ix_audit_request_id"), table_name="audit")
    with op.batch_alter_table("audit", recreate="never") as batch:
        batch.drop_column("request_id")
        batch.drop_column("target")
    with op.batch_alter_table("api_tokens", recreate="never") as batch:
        batch.drop_column("expires_at")
