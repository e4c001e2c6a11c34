"""Shared test helpers for the store: a queued run through the lifecycle, as the API queues it."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from service.runs import operations as ops
from service.runs.operations import Actor
from service.store import Repository

ALICE = Actor("alice", "operator")


def queued_run(
    repo: Repository,
    bench_id: str = "sim-1",
    *,
    document: Mapping[str, Any] | None = None,
    plan: Mapping[str, Any] | None = None,
    points_total: int = 4,
    **kw: Any,
) -> int:
    """A queued run. Without ``plan`` any JSON stands in for it (for tests that never execute
    the run)."""
    document = document or {"name": "map", "points": points_total}
    return ops.start(
        repo,
        ALICE,
        bench_id=bench_id,
        document=document,
        sequence_name=str(document.get("name", "map")),
        plan=plan if plan is not None else {"format": "stand-in"},
        points_total=points_total,
        **kw,
    ).id
