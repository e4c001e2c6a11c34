"""The approval gate: a bench's policy, the review of sequence versions, and the check at start.

A bench whose policy says ``approval_required`` starts a run only with a sequence version an
engineer approved. The flow for one version (a stored sequence row: content-hashed, so a changed
body is a new version): an operator *submits* it, an engineer *approves* or *rejects* it (a
rejected one may be submitted again). The approval records the SHA-256 of the body reviewed and
is frozen from then on (a trigger refuses any change to an approved row, migration 0009). At
start (``check_start``, one call in ``service.runs.operations.start``) the run's document must
hash to an approved version's hash: a new version of an approved sequence, or a body changed
behind the store's back, is refused with the two hashes named.

Every function takes the caller's session; each change writes its audit row in it, so the change
and its audit commit together (a refusal is audited by the caller, as every refused request is).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from service.store import audit
from service.store.catalog import content_hash
from service.store.errors import ApprovalRequired, NotFound, ReviewRefused
from service.store.tables import BenchTable, SequenceApprovalTable, SequenceTable, utcnow


@dataclass(frozen=True)
class Who:
    """Who acts, for the review record and the audit row: a token's name and role, and the
    request the audit row belongs to."""

    name: str | None
    role: str | None
    request_id: str | None = None


@dataclass(frozen=True)
class Approval:
    """The review of one sequence version."""

    sequence_id: int
    name: str
    version: int
    content_hash: str
    state: str  # submitted, approved, rejected
    submitted_by: str | None
    submitted_at: datetime
    submit_note: str | None
    reviewed_by: str | None
    reviewed_role: str | None
    reviewed_at: datetime | None
    review_note: str | None


def _approval(row: SequenceApprovalTable, seq: SequenceTable) -> Approval:
    return Approval(
        sequence_id=row.sequence_id,
        name=seq.name,
        version=seq.version,
        content_hash=row.content_hash,
        state=row.state,
        submitted_by=row.submitted_by,
        submitted_at=row.submitted_at,
        submit_note=row.submit_note,
        reviewed_by=row.reviewed_by,
        reviewed_role=row.reviewed_role,
        reviewed_at=row.reviewed_at,
        review_note=row.review_note,
    )


def _when(at: datetime | None) -> str:
    return f"{at:%Y-%m-%d %H:%M:%S} UTC" if at is not None else "an unknown time"


def _sequence(s: Session, sequence_id: int) -> SequenceTable:
    seq = s.get(SequenceTable, sequence_id)
    if seq is None:
        raise NotFound("sequence", sequence_id)
    return seq


def _row(s: Session, sequence_id: int) -> SequenceApprovalTable | None:
    return s.scalars(
        select(SequenceApprovalTable).where(SequenceApprovalTable.sequence_id == sequence_id)
    ).first()


def _audit(s: Session, who: Who, action: str, target: str, detail: str) -> None:
    audit.add_audit(
        s,
        action,
        "allowed",
        actor_name=who.name,
        actor_role=who.role,
        target=target,
        detail=detail,
        request_id=who.request_id,
    )


def _label(seq: SequenceTable) -> str:
    return f"sequence {seq.id} ({seq.name!r} version {seq.version}, sha256 {seq.content_hash[:12]})"


# --- reviews ------------------------------------------------------------------------------------


def get_approval(s: Session, sequence_id: int) -> Approval | None:
    """The review of the sequence version (None: never submitted); ``NotFound`` if no such
    sequence."""
    seq = _sequence(s, sequence_id)
    row = _row(s, sequence_id)
    return _approval(row, seq) if row is not None else None


def submit(s: Session, sequence_id: int, who: Who, note: str | None = None) -> Approval:
    """Submit the version for an engineer's review (again, after a rejection). ``ReviewRefused``
    if it is awaiting review or approved already."""
    seq = _sequence(s, sequence_id)
    digest = content_hash(seq.body)
    row = _row(s, sequence_id)
    if row is not None and row.state == "approved":
        raise ReviewRefused(
            f"{_label(seq)} was approved by {row.reviewed_by} at {_when(row.reviewed_at)}: an "
            "approved version is frozen and needs no new submission"
        )
    if row is not None and row.state == "submitted":
        raise ReviewRefused(
            f"{_label(seq)} was submitted by {row.submitted_by} at {_when(row.submitted_at)} "
            "and awaits an engineer's review"
        )
    now = utcnow()
    if row is None:
        row = SequenceApprovalTable(sequence_id=sequence_id)
        s.add(row)
    row.content_hash = digest
    row.state = "submitted"
    row.submitted_by, row.submitted_at, row.submit_note = who.name, now, note
    row.reviewed_by = row.reviewed_role = row.reviewed_at = row.review_note = None
    s.flush()
    _audit(s, who, "submit_sequence", f"sequence {seq.id}", f"{_label(seq)} submitted")
    return _approval(row, seq)


def _submitted(s: Session, sequence_id: int, action: str) -> tuple[SequenceTable, Any]:
    seq = _sequence(s, sequence_id)
    row = _row(s, sequence_id)
    if row is None or row.state != "submitted":
        state = "never submitted" if row is None else f"{row.state} already"
        raise ReviewRefused(
            f"cannot {action} {_label(seq)}: it is {state} (only a submitted version can be "
            "approved or rejected; an operator submits it with POST /sequences/{id}/submit)"
        )
    now_hash = content_hash(seq.body)
    if now_hash != row.content_hash:
        raise ReviewRefused(
            f"cannot {action} {_label(seq)}: its body changed since it was submitted (submitted "
            f"sha256 {row.content_hash[:12]}, now {now_hash[:12]}); submit it again"
        )
    return seq, row


def approve(s: Session, sequence_id: int, who: Who, note: str | None = None) -> Approval:
    """An engineer approves the submitted version: the row is frozen from now on, with the hash
    of the body reviewed. ``ReviewRefused`` unless it is submitted and unchanged."""
    seq, row = _submitted(s, sequence_id, "approve")
    row.state = "approved"
    row.reviewed_by, row.reviewed_role, row.reviewed_at = who.name, who.role, utcnow()
    row.review_note = note
    s.flush()
    _audit(s, who, "approve_sequence", f"sequence {seq.id}", f"{_label(seq)} approved")
    return _approval(row, seq)


def reject(s: Session, sequence_id: int, who: Who, reason: str) -> Approval:
    """An engineer rejects the submitted version (it may be submitted again)."""
    seq, row = _submitted(s, sequence_id, "reject")
    row.state = "rejected"
    row.reviewed_by, row.reviewed_role, row.reviewed_at = who.name, who.role, utcnow()
    row.review_note = reason
    s.flush()
    _audit(s, who, "reject_sequence", f"sequence {seq.id}", f"{_label(seq)} rejected: {reason}")
    return _approval(row, seq)


# --- the bench's policy ---------------------------------------------------------------------


def approval_required(s: Session, bench_id: str) -> bool:
    """The bench's policy (``NotFound`` for an unknown bench)."""
    value = s.scalar(select(BenchTable.approval_required).where(BenchTable.id == bench_id))
    if value is None:
        raise NotFound("bench", bench_id)
    return bool(value)


def set_policy(s: Session, bench_id: str, required: bool, who: Who) -> bool:
    """Set the bench's policy, with its audit row; returns the policy now."""
    before = approval_required(s, bench_id)
    s.execute(
        update(BenchTable)
        .where(BenchTable.id == bench_id)
        .values(approval_required=required)
        .execution_options(synchronize_session=False)
    )
    words = "required" if required else "not required"
    change = "unchanged" if before == required else f"was {'' if before else 'not '}required"
    _audit(s, who, "set_policy", f"bench {bench_id}", f"approval {words} ({change})")
    return required


# --- the gate at start ------------------------------------------------------------------------


def check_start(
    s: Session, bench_id: str, sequence_id: int | None, document: Mapping[str, Any]
) -> None:
    """On a bench whose policy requires approval: ``ApprovalRequired`` unless ``document`` (what
    the run will execute: the stored sequence ``sequence_id``, or an inline document, found by
    its hash) is an approved version, unchanged since. Nothing on another bench."""
    if not approval_required(s, bench_id):
        return
    digest = content_hash(document)
    if sequence_id is not None:
        seq: SequenceTable | None = _sequence(s, sequence_id)
    else:
        seq = s.scalars(select(SequenceTable).where(SequenceTable.content_hash == digest)).first()
    row = _row(s, seq.id) if seq is not None else None
    if seq is not None and row is not None and row.state == "approved":
        if digest == row.content_hash and content_hash(seq.body) == row.content_hash:
            return
        raise ApprovalRequired(
            bench_id,
            f"{_label(seq)} changed after approval: approved by {row.reviewed_by} at "
            f"{_when(row.reviewed_at)} with sha256 {row.content_hash[:12]}, the run's sequence "
            f"hashes to {digest[:12]}; store the changed sequence and submit it for approval",
        )
    name = seq.name if seq is not None else str(document.get("name", ""))
    if seq is None:
        this = f"sequence {name!r} (sha256 {digest[:12]}) is not stored"
        todo = (
            "store it (POST /sequences), submit it (POST /sequences/{id}/submit) and have an "
            "engineer approve it (POST /sequences/{id}/approve)"
        )
    else:
        this = f"{_label(seq)} is {_state_text(row)}"
        todo = (
            f"submit it (POST /sequences/{seq.id}/submit) and have an engineer approve it "
            f"(POST /sequences/{seq.id}/approve)"
        )
    approved = _approved_versions(s, name)
    if approved:
        latest = approved[-1]
        raise ApprovalRequired(
            bench_id,
            f"sequence {name!r} changed after approval (hash differs): version "
            f"{latest.version} (sequence {latest.sequence_id}, sha256 "
            f"{latest.content_hash[:12]}) was approved by {latest.reviewed_by} at "
            f"{_when(latest.reviewed_at)}; {this}: {todo}, or start sequence "
            f"{latest.sequence_id}",
        )
    raise ApprovalRequired(bench_id, f"{this}: {todo} before starting it here")


def _state_text(row: SequenceApprovalTable | None) -> str:
    if row is None:
        return "not approved (never submitted)"
    if row.state == "submitted":
        return f"not approved yet (submitted by {row.submitted_by}, awaiting review)"
    return f"not approved (rejected by {row.reviewed_by}: {row.review_note})"


def _approved_versions(s: Session, name: str) -> list[Approval]:
    rows = s.execute(
        select(SequenceApprovalTable, SequenceTable)
        .join(SequenceTable, SequenceTable.id == SequenceApprovalTable.sequence_id)
        .where(SequenceTable.name == name, SequenceApprovalTable.state == "approved")
        .order_by(SequenceTable.version)
    ).all()
    return [_approval(a, q) for a, q in rows]
