"""The operator console at ``/``: one static page and a small vanilla JS module, served by the
service itself (no CDN, no build step; ``docs/console.md`` says why).

The page talks only to the JSON API and the run stream, with the token the operator enters once
per browser session (``sessionStorage``) sent as ``Authorization: Bearer``; the stream is read
with ``fetch`` (an ``EventSource`` cannot send that header, and a token in a URL would end up in
logs and history). The page itself needs no token: it holds no data. A Content-Security-Policy
keeps every request the page makes on this host.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, Field

from service.api.deps import Viewer
from service.api.schemas import error_responses, example_response

STATIC = Path(__file__).parent / "static"
CONSOLE_STATIC = "/console-static"

#: the page and its scripts may reach this host only (and draw images made in the page)
CSP = (
    "default-src 'self'; connect-src 'self'; img-src 'self' data: blob:; "
    "style-src 'self'; script-src 'self'; object-src 'none'; base-uri 'none'; "
    "frame-ancestors 'none'; form-action 'self'"
)
HEADERS = {
    "Content-Security-Policy": CSP,
    "Cache-Control": "no-cache",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}


class WhoAmI(BaseModel):
    name: str = Field(examples=["alice"])
    role: str = Field(description="viewer, operator, admin or engineer", examples=["operator"])


router = APIRouter(tags=["tokens"])


@router.get(
    "/whoami",
    summary="The caller's token name and role (the console shows operators their buttons)",
    response_model=WhoAmI,
    responses={
        200: example_response({"name": "alice", "role": "operator"}),
        **error_responses(401, 403),
    },
)
def whoami(caller: Viewer) -> WhoAmI:
    return WhoAmI(name=caller.name, role=caller.role.value)


def install_console(app: FastAPI) -> None:
    """``GET /`` (the page), its assets under ``/console-static`` and ``GET /whoami``."""
    app.include_router(router)
    app.mount(CONSOLE_STATIC, StaticFiles(directory=STATIC), name="console-static")

    @app.get("/", include_in_schema=False)
    def console() -> FileResponse:
        return FileResponse(STATIC / "index.html", media_type="text/html", headers=HEADERS)
