"""Files a run leaves beside the database, under the service's ``data_dir``: raw CAN logs
(``runs/<id>/can.blf``, ``can-2.blf`` ... one per attempt of a resumed run)."""

from __future__ import annotations

from pathlib import Path


def can_logs(data_dir: Path, run_id: int) -> list[Path]:
    """The raw CAN logs of a run, oldest first (a resumed run has one per attempt)."""
    folder = data_dir / "runs" / str(run_id)
    found = [p for p in folder.glob("can*.blf") if p.is_file()] if folder.is_dir() else []
    return sorted(found, key=lambda p: (len(p.name), p.name))


def next_can_log_path(data_dir: Path, run_id: int) -> Path:
    existing = can_logs(data_dir, run_id)
    name = "can.blf" if not existing else f"can-{len(existing) + 1}.blf"
    return data_dir / "runs" / str(run_id) / name
