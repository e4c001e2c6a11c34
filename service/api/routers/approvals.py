"""The approval gate over HTTP: a bench's policy, sequence reviews, released run reports.

* ``PUT /benches/{id}/policy`` (admin) sets whether the bench requires approved sequences;
  ``GET`` reads it;
* ``POST /sequences/{id}/submit`` (operator), ``/approve`` and ``/reject`` (engineer),
  ``GET /sequences/{id}/approval``;
* ``POST /runs/{id}/release`` (engineer) releases an ended run's report, which then cannot
  change; ``GET /runs/{id}/release``.

Each change and its audit row commit in one transaction (``service.store.approvals``,
``service.store.releases``); a refusal (409) is audited by the request audit with its message.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Body, Path
from pydantic import BaseModel, Field, StrictBool

from service.api.auth import Principal
from service.api.deps import Engineer, Operator, PolicyAdmin, ServicesDep, Viewer
from service.api.errors import StrictJSONRoute
from service.api.schemas import (
    BENCH_ID_PATTERN,
    MAX_ID,
    Strict,
    error_responses,
    example_response,
)
from service.store import approvals, releases
from service.store.approvals import Approval, Who
from service.store.errors import NotFound

router = APIRouter(route_class=StrictJSONRoute)

SequenceId = Annotated[int, Path(ge=1, le=MAX_ID, description="stored sequence id", examples=[1])]
RunId = Annotated[int, Path(ge=1, le=MAX_ID, description="run id", examples=[1])]
BenchId = Annotated[str, Path(pattern=BENCH_ID_PATTERN, examples=["sim-1"])]


class ReviewNote(Strict):
    note: str | None = Field(None, max_length=2000, examples=["limits checked against the DUT"])


class RejectRequest(Strict):
    reason: str = Field(min_length=1, max_length=2000, examples=["reference point missing"])


class PolicyRequest(Strict):
    approval_required: StrictBool = Field(
        description="runs start on this bench only with sequence versions an engineer approved"
    )


class PolicyPublic(BaseModel):
    bench_id: str
    approval_required: bool


class ApprovalPublic(BaseModel):
    sequence_id: int
    name: str
    version: int
    content_hash: str = Field(description="SHA-256 of the body reviewed (frozen once approved)")
    state: str = Field(description="submitted, approved or rejected")
    submitted_by: str | None
    submitted_at: datetime
    submit_note: str | None
    reviewed_by: str | None
    reviewed_role: str | None
    reviewed_at: datetime | None
    review_note: str | None


class ReleasePublic(BaseModel):
    run_id: int
    approver: str
    role: str
    released_at: datetime
    record_sha256: str = Field(description="SHA-256 of the run's canonical JSON record")
    note: str | None


EXAMPLE_APPROVAL: dict[str, Any] = {
    "sequence_id": 1,
    "name": "small-map",
    "version": 1,
    "content_hash": "5f1c0e3a9b7d4c2e8f6a1b3c5d7e9f0a2b4c6d8e0f1a3b5c7d9e1f3a5b7c9d1e",
    "state": "approved",
    "submitted_by": "olga",
    "submitted_at": "2026-01-05T09:00:00Z",
    "submit_note": None,
    "reviewed_by": "erik",
    "reviewed_role": "engineer",
    "reviewed_at": "2026-01-05T09:30:00Z",
    "review_note": "limits checked",
}
EXAMPLE_RELEASE: dict[str, Any] = {
    "run_id": 1,
    "approver": "erik",
    "role": "engineer",
    "released_at": "2026-01-05T12:00:00Z",
    "record_sha256": "9a0b1c2d3e4f5a6b7c8d9e0f1a2b3c4d5e6f7a8b9c0d1e2f3a4b5c6d7e8f9a0b",
    "note": None,
}


def _who(caller: Principal) -> Who:
    return Who(caller.name, caller.role.value, caller.request_id)


def _public(approval: Approval) -> ApprovalPublic:
    return ApprovalPublic.model_validate(approval, from_attributes=True)


NoteBody = Annotated[ReviewNote | None, Body(examples=[{"note": "limits checked"}])]


# --- the bench's policy -----------------------------------------------------------------------


@router.get(
    "/benches/{bench_id}/policy",
    tags=["benches"],
    summary="The bench's approval policy",
    response_model=PolicyPublic,
    responses={
        200: example_response({"bench_id": "sim-1", "approval_required": True}),
        **error_responses(401, 403, 404, 422),
    },
)
def get_policy(bench_id: BenchId, services: ServicesDep, _caller: Viewer) -> PolicyPublic:
    with services.repo.reading() as s:
        return PolicyPublic(
            bench_id=bench_id, approval_required=approvals.approval_required(s, bench_id)
        )


@router.put(
    "/benches/{bench_id}/policy",
    tags=["benches"],
    summary="Set whether runs on the bench need an engineer's approval of their sequence (admin)",
    response_model=PolicyPublic,
    responses={
        200: example_response({"bench_id": "sim-1", "approval_required": True}),
        **error_responses(401, 403, 404, 413, 422),
    },
)
def set_policy(
    bench_id: BenchId,
    services: ServicesDep,
    caller: PolicyAdmin,
    body: Annotated[PolicyRequest, Body(examples=[{"approval_required": True}])],
) -> PolicyPublic:
    with services.repo.transaction() as s:
        now = approvals.set_policy(s, bench_id, body.approval_required, _who(caller))
    return PolicyPublic(bench_id=bench_id, approval_required=now)


# --- sequence reviews -------------------------------------------------------------------------

REVIEW_RESPONSES = {
    200: example_response(EXAMPLE_APPROVAL),
    **error_responses(401, 403, 404, 409, 413, 422),
}


@router.get(
    "/sequences/{sequence_id}/approval",
    tags=["sequences"],
    summary="The review of a stored sequence version (404 if it was never submitted)",
    response_model=ApprovalPublic,
    responses={200: example_response(EXAMPLE_APPROVAL), **error_responses(401, 403, 404, 422)},
)
def get_approval(sequence_id: SequenceId, services: ServicesDep, _caller: Viewer) -> ApprovalPublic:
    with services.repo.reading() as s:
        approval = approvals.get_approval(s, sequence_id)
    if approval is None:
        raise NotFound("approval of sequence", sequence_id)
    return _public(approval)


@router.post(
    "/sequences/{sequence_id}/submit",
    tags=["sequences"],
    summary="Submit a stored sequence version for an engineer's review (operator)",
    response_model=ApprovalPublic,
    responses=REVIEW_RESPONSES,
)
def submit_sequence(
    sequence_id: SequenceId, services: ServicesDep, caller: Operator, body: NoteBody = None
) -> ApprovalPublic:
    with services.repo.transaction() as s:
        approval = approvals.submit(s, sequence_id, _who(caller), body.note if body else None)
    return _public(approval)


@router.post(
    "/sequences/{sequence_id}/approve",
    tags=["sequences"],
    summary="Approve a submitted sequence version: it is frozen with its hash (engineer)",
    response_model=ApprovalPublic,
    responses=REVIEW_RESPONSES,
)
def approve_sequence(
    sequence_id: SequenceId, services: ServicesDep, caller: Engineer, body: NoteBody = None
) -> ApprovalPublic:
    with services.repo.transaction() as s:
        approval = approvals.approve(s, sequence_id, _who(caller), body.note if body else None)
    return _public(approval)


@router.post(
    "/sequences/{sequence_id}/reject",
    tags=["sequences"],
    summary="Reject a submitted sequence version, saying why (engineer)",
    response_model=ApprovalPublic,
    responses=REVIEW_RESPONSES,
)
def reject_sequence(
    sequence_id: SequenceId,
    services: ServicesDep,
    caller: Engineer,
    body: Annotated[RejectRequest, Body(examples=[{"reason": "reference point missing"}])],
) -> ApprovalPublic:
    with services.repo.transaction() as s:
        approval = approvals.reject(s, sequence_id, _who(caller), body.reason)
    return _public(approval)


# --- released reports -------------------------------------------------------------------------


@router.get(
    "/runs/{run_id}/release",
    tags=["runs"],
    summary="The release of a run's report (404 if it has not been released)",
    response_model=ReleasePublic,
    responses={200: example_response(EXAMPLE_RELEASE), **error_responses(401, 403, 404, 422)},
)
def get_release(run_id: RunId, services: ServicesDep, _caller: Viewer) -> ReleasePublic:
    services.repo.get_run(run_id)  # NotFound: 404 naming the run
    with services.repo.reading() as s:
        found = releases.release_of(s, run_id)
    if found is None:
        raise NotFound("release of run", run_id)
    return ReleasePublic.model_validate(found)


@router.post(
    "/runs/{run_id}/release",
    tags=["runs"],
    summary="Release an ended run's report: recorded with the hash of the run's record, which "
    "then cannot change (engineer)",
    status_code=201,
    response_model=ReleasePublic,
    responses={
        201: example_response(EXAMPLE_RELEASE),
        **error_responses(401, 403, 404, 409, 413, 422),
    },
)
def release_report(
    run_id: RunId, services: ServicesDep, caller: Engineer, body: NoteBody = None
) -> ReleasePublic:
    with services.repo.transaction() as s:
        found = releases.release(s, run_id, _who(caller), body.note if body else None)
    return ReleasePublic.model_validate(found)
