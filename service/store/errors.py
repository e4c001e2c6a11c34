"""The store's exceptions: one hierarchy for the database boundary (STYLE 9).

``InvalidTransition`` is the engine's (``service.runs.states``); the repository raises it
unchanged so the API maps it to 409 in one place.
"""

from __future__ import annotations


class StoreError(Exception):
    """Base of everything ``service.store`` raises on purpose."""


class DatabaseUnavailable(StoreError):
    """The database cannot be reached (or opened). The message names the URL without password."""

    def __init__(self, url: str, cause: str) -> None:
        if url.startswith("sqlite"):
            hint = "Check that the file's directory exists and is writable"
        else:
            hint = "Check that the server is running"
        super().__init__(
            f"cannot connect to the database at {url}: {cause}. {hint}, and that "
            "DRIVEBENCH_DATABASE_URL (or --database-url) is right."
        )
        self.url = url
        self.cause = cause


class MigrationsNotFound(StoreError):
    """The Alembic script directory (``migrations/``) could not be located."""


class NotFound(StoreError):
    """A row that was asked for by id does not exist (the API maps it to 404)."""

    def __init__(self, what: str, key: object) -> None:
        super().__init__(f"{what} {key!r} not found")
        self.what = what
        self.key = key


class DuplicatePoint(StoreError):
    """A point index that already has a committed result for this run (never stored twice)."""

    def __init__(self, run_id: int, index: int) -> None:
        super().__init__(
            f"run {run_id} already has a committed result for point index {index}; a point is "
            "never stored twice (resume skips committed points)"
        )
        self.run_id = run_id
        self.index = index


class TokenNameTaken(StoreError):
    """``create_token`` with a name that another token already has."""

    def __init__(self, name: str) -> None:
        super().__init__(f"an API token named {name!r} already exists; choose another --name")
        self.name = name


class ApprovalRequired(StoreError):
    """A run refused on a bench whose policy requires approval: its sequence version is not
    approved, or it changed after approval (its hash differs). The API maps it to 409."""

    def __init__(self, bench_id: str, why: str) -> None:
        super().__init__(f"bench {bench_id!r} requires approved sequences: {why}")
        self.bench_id = bench_id


class ReviewRefused(StoreError):
    """A review step that does not apply to the sequence's (or run's) review state: approving a
    version nobody submitted, submitting an approved one, releasing a run that has not ended,
    releasing one twice (API: 409). The message names the state and what to do."""


class RunReleased(StoreError):
    """A change to a run whose report was released (API: 409): a released report cannot
    change, so neither can the results and record it was made of."""

    def __init__(self, run_id: int, what: str, approver: str, released_at: str, sha: str) -> None:
        super().__init__(
            f"run {run_id} was released by {approver} at {released_at} (record sha256 "
            f"{sha[:12]}): {what} refused, a released report and the results it was made of "
            "cannot change"
        )
        self.run_id = run_id


class InvalidActionRequest(StoreError):
    """An operator request (pause/abort/stop) that does not apply to the run in its state."""


def is_unique_violation(exc: Exception) -> bool:
    """True if ``exc`` (an ``IntegrityError``) is a unique-constraint violation: another process
    inserted the same new row at the same moment (worth retrying), not a broken CHECK or
    foreign key (a bug, not a race)."""
    orig = getattr(exc, "orig", None)
    if getattr(orig, "sqlstate", None) == "23505":  # PostgreSQL unique_violation
        return True
    return "UNIQUE constraint failed" in str(orig)  # SQLite
