"""Benches and stored sequences, on a session the caller holds (one transaction is the caller's).

A sequence body is content-hashed: the same body is always the same row; a new body under an
existing name gets the next version number.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.jsonsafe import json_safe
from service.store.convert import bench_row, sequence_row
from service.store.errors import NotFound
from service.store.rows import BenchRow, Page, SequenceRow
from service.store.tables import BenchTable, SequenceTable, utcnow


def content_hash(body: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON of ``body`` (sorted keys, no whitespace)."""
    canonical = json.dumps(json_safe(body), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def upsert_bench(s: Session, bench_id: str, kind: str, profile: Mapping[str, Any]) -> BenchRow:
    """Register a bench (or refresh its kind and profile snapshot). Raises ``IntegrityError``
    if another process inserted it at the same moment (the caller retries)."""
    row = s.get(BenchTable, bench_id)
    if row is None:
        row = BenchTable(id=bench_id, kind=kind, profile=json_safe(profile))
        s.add(row)
    else:
        row.kind = kind
        row.profile = json_safe(profile)
        row.updated_at = utcnow()
    s.flush()
    return bench_row(row)


def ensure_bench(s: Session, bench_id: str, kind: str, profile: Mapping[str, Any]) -> BenchRow:
    """The bench's row, inserted if it is not registered yet (an existing one is left as it
    is: its profile is its owner's to refresh)."""
    row = s.get(BenchTable, bench_id)
    if row is None:
        row = BenchTable(id=bench_id, kind=kind, profile=json_safe(profile))
        s.add(row)
        s.flush()
    return bench_row(row)


def get_bench(s: Session, bench_id: str) -> BenchRow:
    row = s.get(BenchTable, bench_id)
    if row is None:
        raise NotFound("bench", bench_id)
    return bench_row(row)


def list_benches(s: Session) -> list[BenchRow]:
    return [bench_row(r) for r in s.scalars(select(BenchTable).order_by(BenchTable.id))]


def put_sequence(s: Session, name: str, body: Mapping[str, Any]) -> SequenceRow:
    """The row of ``body`` (stored now if new). A concurrent insert of the same body or version
    raises ``IntegrityError`` at the flush: the caller retries its whole transaction (no
    savepoints: pysqlite commits on releasing an outermost one)."""
    clean = json_safe(body)
    digest = content_hash(clean)
    found = s.scalars(select(SequenceTable).where(SequenceTable.content_hash == digest)).first()
    if found is not None:
        return sequence_row(found)
    latest = s.scalar(select(func.max(SequenceTable.version)).where(SequenceTable.name == name))
    row = SequenceTable(name=name, version=(latest or 0) + 1, content_hash=digest, body=clean)
    s.add(row)
    s.flush()
    return sequence_row(row)


def get_sequence(s: Session, sequence_id: int) -> SequenceRow:
    row = s.get(SequenceTable, sequence_id)
    if row is None:
        raise NotFound("sequence", sequence_id)
    return sequence_row(row)


def list_sequences(
    s: Session, *, name: str | None = None, offset: int = 0, limit: int = 100
) -> Page[SequenceRow]:
    where = [] if name is None else [SequenceTable.name == name]
    total = s.scalar(select(func.count()).select_from(SequenceTable).where(*where)) or 0
    rows = s.scalars(
        select(SequenceTable).where(*where).order_by(SequenceTable.id).offset(offset).limit(limit)
    )
    return Page([sequence_row(r) for r in rows], total, offset, limit)
