"""Runs whose owner is gone, found without a restart (the API's reconciler).

A bench's executing runs are orphans when its lease is free (the lock died with its holder, or
the holder was cut off from the database) **and** its owner's heartbeat has not moved for
``quiet_s`` of this process's own clock. The second condition keeps the reconciler off a run
whose worker is alive: one that lost its lease (its lock's connection cut) goes on beating
``stopping`` while it brings the bench to rest and ends the run itself, with the true reason.
No clock of another host is compared: only whether the heartbeat value changed between two
looks of this one.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from datetime import datetime

from service.runs.operations import mark_interrupted
from service.store import Repository
from service.store import leases as lease_rows
from service.store.rows import RunRow

#: how long a free lease's heartbeat must stand still before its runs are reconciled (four
#: heartbeats: a live worker beats every 0.5 s)
ORPHAN_QUIET_S = 2.0


class OrphanWatch:
    def __init__(
        self,
        repo: Repository,
        *,
        quiet_s: float = ORPHAN_QUIET_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._repo = repo
        self._quiet_s = quiet_s
        self._clock = clock
        #: bench -> (when this process first saw its lease free with this heartbeat, heartbeat)
        self._silent: dict[str, tuple[float, datetime | None]] = {}

    def look(self, is_free: Callable[[str], bool]) -> list[RunRow]:
        """Reconcile the runs of every bench whose owner has been gone for ``quiet_s``: they
        become interrupted (aborted, with an abort pending). ``is_free(bench_id)`` asks the
        bench's lease. The runs changed."""
        now = self._clock()
        benches = sorted({r.bench_id for r in self._repo.executing_runs()})
        for gone in set(self._silent) - set(benches):
            del self._silent[gone]
        changed: list[RunRow] = []
        for bench_id in benches:
            if not is_free(bench_id):
                self._silent.pop(bench_id, None)
                continue
            with self._repo.reading() as s:
                row = lease_rows.get(s, bench_id)
            beat = None if row is None else row.heartbeat_at
            since, seen = self._silent.get(bench_id, (now, beat))
            if seen != beat:  # it beat since the last look: alive, stopping its bench
                since = now
            self._silent[bench_id] = (since, beat)
            if now - since < self._quiet_s:
                continue
            silent_s = now - since
            changed += mark_interrupted(
                self._repo,
                f"the worker of bench {bench_id} is gone: its lease is free and its heartbeat "
                f"has not moved for {silent_s:.1f} s (the process died or lost the database); "
                "POST /runs/{id}/resume continues at the first point without a result",
                bench_id=bench_id,
            )
            del self._silent[bench_id]
        return changed
