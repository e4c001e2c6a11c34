"""The FastAPI app factory. Everything is built here from ``Settings``; nothing at import time.

``create_app(settings)`` connects the repository, describes the benches from their configuration
(``service.composition``: nothing is opened; each bench's worker owns it, in a process of its own,
``drivebench worker``), the wake-up channel to the workers, the SSE broker, the routers, the
reconciler of runs whose owner is gone, the operator console at ``/`` (``service.api.console``)
and the offline docs UI (Swagger UI 5 assets served
from the ``swagger-ui-py`` package, no CDN). Migrations are the caller's (``drivebench
serve``): the factory assumes a migrated database.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from anyio import to_thread
from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles

from service.api.auth import TokenCache, install_request_audit
from service.api.cache import PointsCache
from service.api.choices import declare_bench_ids
from service.api.console import install_console
from service.api.errors import BodyLimitMiddleware, install_error_handlers, json_invalid_handler
from service.api.services import Services
from service.composition import build_benches
from service.live import Broker
from service.settings import Settings
from service.store import Repository, catalog, connect
from service.wakeup import wakeup_for

log = logging.getLogger(__name__)

DOCS_STATIC = "/docs-static"

DESCRIPTION = """
drivebench runs automated tests on an electric-drive test bed (a torque-controlled drive motor
against a speed-controlled dynamometer): efficiency maps, temperature-rise holds, step responses.

**Start here:** click *Authorize* and paste a token (`drivebench token create --role operator`),
then `POST /runs` with the example body to start the shipped efficiency map on `sim-1`; follow it
with `GET /runs/{run_id}` and download `GET /runs/{run_id}/efficiency-map.csv`.

Roles: `viewer` reads; `operator` also starts, pauses, resumes, aborts and stops runs and submits
sequences for review; `admin` also manages tokens and sets a bench's approval policy; `engineer`
also approves sequences and releases run reports. Numbers are finite JSON numbers (NaN/Infinity
are refused).
"""

TAGS = [
    {"name": "benches", "description": "the test beds this service drives"},
    {"name": "sequences", "description": "stored test sequences, validation and preview"},
    {"name": "library", "description": "the sequences shipped with drivebench"},
    {"name": "runs", "description": "queued and executed runs: control, results, live stream"},
    {"name": "tokens", "description": "API tokens (admin role)"},
    {"name": "health", "description": "liveness of the service and its database"},
]


#: threads that run the blocking parts of requests (database reads and writes, exports): chosen,
#: not anyio's default 40. A read is ~0.1 ms of Python under one interpreter lock on 2 cores;
#: more threads than this only queue for the lock, fewer would let one slow export (a PNG)
#: and a few writers waiting for SQLite's lock stall the pollers
API_THREADS = 16
#: the API's connections: one per request thread, the reconciler's, and one per thread of the
#: event loop's default executor (the SSE streams' reads, ``asyncio.to_thread``)
API_POOL_SIZE = API_THREADS + 1 + min(32, (os.cpu_count() or 1) + 4)

#: how often the API looks for runs whose worker is gone (their bench's lease is free)
RECONCILE_S = 1.0


def reconcile_forever(services: Services, stop: threading.Event) -> None:
    """Every ``RECONCILE_S``: runs left executing on a bench whose lease is free and whose
    heartbeat stands still (``service.runs.orphans``) become interrupted (aborted, with an abort
    pending), without waiting for a restart."""
    from service.ownership import probe_free
    from service.runs.orphans import OrphanWatch

    url = services.settings.database_url
    watch = OrphanWatch(services.repo)
    while not stop.wait(RECONCILE_S):
        try:
            with services.repo.engine.connect() as conn:
                for run in watch.look(lambda bench_id: probe_free(url, bench_id, conn)):
                    log.warning("run %d: %s (%s)", run.id, run.state.value, run.reason)
        except Exception:  # the database may be away: look again later
            log.debug("reconciling orphaned runs failed", exc_info=True)


def _swagger_assets_dir() -> str:
    """Swagger UI 5 (it reads OpenAPI 3.1, which FastAPI emits) from the ``swagger-ui-py``
    package, found without importing it (its web-framework handlers are not needed).

    ``swagger-ui-bundle`` ships Swagger UI 4, which refuses OpenAPI 3.1 ("Unable to render this
    definition"), so it cannot serve these docs.
    """
    spec = importlib.util.find_spec("swagger_ui")
    locations = list(spec.submodule_search_locations or []) if spec else []
    for location in locations:
        static = Path(location) / "static"
        if (static / "swagger-ui-bundle.js").is_file():
            return str(static)
    raise RuntimeError(
        "the Swagger UI assets were not found: install the swagger-ui-py package "
        "(pip install swagger-ui-py); the docs UI serves them itself, never from a CDN"
    )


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("drivebench")
    except PackageNotFoundError:
        return "unknown"


def create_app(settings: Settings, *, repo: Repository | None = None) -> FastAPI:
    """The app for ``settings``: benches (from their configuration; their workers run in
    processes of their own), routes, docs, and the reconciler of runs whose owner is gone.
    Pass ``repo`` to share one."""
    from service.api.routers import (
        approvals,
        benches,
        calibrations,
        compare,
        health,
        library,
        reports,
        runs,
        sensors,
        sequences,
        tokens,
    )

    if repo is None:
        _engine, sessions = connect(settings.database_url, pool_size=API_POOL_SIZE)
        repo = Repository(sessions)
    slots = build_benches(settings)
    broker = Broker()
    services = Services(
        settings,
        repo,
        broker,
        {s.id: s for s in slots},
        PointsCache(repo),
        TokenCache(settings.token_cache_s),
        wakeup_for(settings.database_url, repo.engine, settings.data_dir),
        version=_version(),
    )
    broker.add_listener(services.points.on_message)
    for slot in slots:  # so that runs can be queued before the bench's worker registered it
        with repo.transaction() as s:
            catalog.ensure_bench(s, slot.id, slot.kind, slot.snapshot)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        to_thread.current_default_thread_limiter().total_tokens = API_THREADS
        stop = threading.Event()
        reconciler = threading.Thread(
            target=reconcile_forever,
            args=(services, stop),
            name="reconciler",
            daemon=True,
        )
        reconciler.start()
        try:
            yield
        finally:
            services.shutting_down.set()
            stop.set()
            reconciler.join(5.0)

    app = FastAPI(
        title="drivebench",
        version=_version(),
        description=DESCRIPTION,
        openapi_tags=TAGS,
        docs_url=None,
        redoc_url=None,
        lifespan=lifespan,
    )
    app.state.services = services
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    install_error_handlers(app)
    install_request_audit(app)
    app.add_exception_handler(RequestValidationError, json_invalid_handler)

    # compare before runs: /runs/compare is not a /runs/{run_id}
    for module in (
        benches,
        sensors,
        calibrations,
        sequences,
        library,
        approvals,
        compare,
        runs,
        reports,
        tokens,
        health,
    ):
        app.include_router(module.router)
    declare_bench_ids(app, [*services.benches, *(b.id for b in repo.list_benches())])

    app.mount(DOCS_STATIC, StaticFiles(directory=_swagger_assets_dir()), name="docs-static")
    install_console(app)

    @app.get("/docs", include_in_schema=False)
    def docs() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title="drivebench API",
            swagger_js_url=f"{DOCS_STATIC}/swagger-ui-bundle.js",
            swagger_css_url=f"{DOCS_STATIC}/swagger-ui.css",
            swagger_favicon_url=f"{DOCS_STATIC}/favicon-32x32.png",
            swagger_ui_parameters={
                "persistAuthorization": True,
                "validatorUrl": None,  # no badge fetched from validator.swagger.io
            },
        )

    return app
