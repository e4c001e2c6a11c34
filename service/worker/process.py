"""A bench's worker process: ``drivebench worker`` (and each of ``drivebench serve``'s workers).

In order, before any bus I/O: connect to the database, take the bench's lease (a process that
cannot exits ``EXIT_LEASE`` naming the holder, having sent nothing and touched no run), register
the bench, mark the runs its bench left executing as interrupted (their owner is gone: the lease
was free), then claim and execute runs until SIGTERM or SIGINT: the run in progress is brought
to a safe stop and ends ``interrupted`` (resumable), the lease is released, exit status 0.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import sys
from types import FrameType
from typing import TextIO

from service.composition import BenchSlot, CompositionError, build_benches
from service.ownership import LeaseError, LeaseHeld, open_lease
from service.settings import Settings
from service.store import DatabaseUnavailable, Repository, catalog, connect
from service.store.db import check_durable_location
from service.wakeup import listener_for
from service.worker.handshake import PARENT_ENV, READY
from service.worker.loop import Worker, recover
from service.worker.realtime import raise_priority

log = logging.getLogger(__name__)

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_DATABASE = 3
EXIT_BENCH = 4
EXIT_LEASE = 5


def pick_slot(settings: Settings, bench_id: str | None) -> BenchSlot:
    slots = build_benches(settings)
    if bench_id is None:
        if len(slots) != 1:
            raise CompositionError(
                f"one bench per worker process: give one --bench (configured: "
                f"{', '.join(s.id for s in slots)})"
            )
        return slots[0]
    for slot in slots:
        if slot.id == bench_id:
            return slot
    raise CompositionError(
        f"no configured bench is named {bench_id!r} (configured: {', '.join(s.id for s in slots)})"
    )


def stop_with_parent() -> None:
    """A worker started by ``drivebench serve`` stops when serve is gone, even killed (-9): the
    kernel sends it SIGTERM (Linux ``PR_SET_PDEATHSIG``) and it brings its bench to a safe
    stop. Without this an orphaned worker would go on commanding the bench."""
    parent = os.environ.get(PARENT_ENV)
    if not parent:
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        log.warning("cannot ask to be stopped with the parent process (not Linux?)")
    if str(os.getppid()) != parent:  # it died before we asked
        os.kill(os.getpid(), signal.SIGTERM)


def run_worker(
    settings: Settings,
    bench_id: str | None = None,
    *,
    out: TextIO = sys.stdout,
    err: TextIO = sys.stderr,
    slot: BenchSlot | None = None,
) -> int:
    """Own one bench and execute its runs until asked to stop; the process's exit status.
    ``slot``: the bench, if not the configured one named ``bench_id`` (embedding, tests)."""

    def fail(message: str, code: int) -> int:
        print(f"drivebench worker: {message}", file=err, flush=True)
        return code

    stopping: list[Worker] = []

    def stop(signum: int, _frame: FrameType | None) -> None:
        log.info("worker: %s: stopping", signal.Signals(signum).name)
        for w in stopping:
            w.request_stop()
        if not stopping:  # not owning anything yet: nothing to stop safely
            raise SystemExit(EXIT_OK)

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, stop)
    stop_with_parent()

    try:
        slot = slot or pick_slot(settings, bench_id)
    except CompositionError as exc:
        return fail(str(exc), EXIT_BENCH)
    if slot.kind == "can":  # before any thread starts: they inherit the policy
        print(
            f"drivebench worker: {slot.id}: {raise_priority(settings.worker_rt_priority)}",
            file=err,
            flush=True,
        )
    try:
        check_durable_location(settings.database_url)
        engine, sessions = connect(settings.database_url)
    except DatabaseUnavailable as exc:
        return fail(str(exc), EXIT_DATABASE)
    repo = Repository(sessions)
    try:
        with repo.transaction() as s:  # the row the lease's row refers to; profile refreshed later
            catalog.ensure_bench(s, slot.id, slot.kind, slot.snapshot)
        lease = open_lease(
            repo,
            settings.database_url,
            slot.id,
            engine=engine,
            takeover_s=settings.lease_takeover_s,
        )
        try:
            lease.acquire()
        except LeaseHeld as exc:
            return fail(str(exc), EXIT_LEASE)
        except LeaseError as exc:
            return fail(f"bench {slot.id}: {exc}", EXIT_LEASE)
        listener = listener_for(settings.database_url, engine, settings.data_dir, slot.id)
        worker = Worker(
            slot,
            repo,
            lease=lease,
            listener=listener,
            poll_s=settings.worker_poll_s,
            data_dir=settings.data_dir,
        )
        stopping.append(worker)
        try:
            repo.upsert_bench(slot.id, slot.kind, slot.snapshot)
            for run in recover(repo, slot.id):
                print(
                    f"drivebench worker: run {run.id} on {slot.id} was {run.state.value} "
                    f"({run.reason})",
                    file=err,
                    flush=True,
                )
            print(f"{READY} {slot.id}", file=out, flush=True)
            worker.run_forever()
        finally:
            listener.close()
            lease.release()
    except DatabaseUnavailable as exc:
        return fail(str(exc), EXIT_DATABASE)
    finally:
        engine.dispose()
    return EXIT_OK
