"""Domain errors -> HTTP status codes, in one place (STYLE 7).

Every error body has the same shape as FastAPI's validation errors: ``{"detail": ...}`` where
``detail`` is a message or a list of ``{"loc", "msg", "type"}`` items naming the field.

* ``SequenceError`` (the sequence does not fit the language or the bench) -> 422 with details
* ``InvalidTransition`` (a run state change the table refuses) -> 409
* ``NotFound`` (store) -> 404; ``BenchBusy`` (``start: "now"`` on a busy bench) -> 409
* ``DatabaseUnavailable`` while serving -> 503
* a body over the limit -> 413 (``BodyLimitMiddleware``), NaN/Infinity in JSON -> 422
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Callable
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from sequences import SequenceError
from service.jsonsafe import json_safe
from service.runs.operations import BenchBusy
from service.runs.states import InvalidTransition
from service.store.errors import DatabaseUnavailable, NotFound

log = logging.getLogger(__name__)


class UnknownBench(Exception):
    """A run asked for a bench this service does not have (422: the request names it)."""

    def __init__(self, bench_id: str, known: list[str]) -> None:
        super().__init__(f"bench {bench_id!r} does not exist; known benches: {', '.join(known)}")
        self.bench_id = bench_id


def sequence_error_items(exc: SequenceError) -> list[dict[str, Any]]:
    """``SequenceError`` details in the ``{"loc", "msg", "type", ...}`` form of FastAPI errors,
    with ``loc`` starting at ``body`` and the field, value and limit of each problem."""
    items = []
    for d in exc.details:
        item = d.to_dict()
        item["loc"] = ["body", *item.get("loc", [])]
        items.append(json_safe(item))
    if not items:
        items.append({"loc": ["body"], "msg": str(exc), "type": f"sequence_{exc.kind}"})
    return items


def install_error_handlers(app: FastAPI) -> None:
    async def sequence_error(_request: Request, exc: Exception) -> Response:
        assert isinstance(exc, SequenceError)
        return JSONResponse(status_code=422, content={"detail": sequence_error_items(exc)})

    async def transition(_request: Request, exc: Exception) -> Response:
        return JSONResponse(status_code=409, content={"detail": str(exc)})

    async def not_found(_request: Request, exc: Exception) -> Response:
        return JSONResponse(status_code=404, content={"detail": str(exc)})

    async def busy(_request: Request, exc: Exception) -> Response:
        return JSONResponse(status_code=409, content={"detail": str(exc)})

    async def unknown_bench(_request: Request, exc: Exception) -> Response:
        assert isinstance(exc, UnknownBench)
        item = {
            "loc": ["body", "bench"],
            "msg": str(exc),
            "type": "unknown_bench",
            "input": exc.bench_id,
        }
        return JSONResponse(status_code=422, content={"detail": [item]})

    async def unavailable(_request: Request, exc: Exception) -> Response:
        log.error("%s", exc)
        return JSONResponse(status_code=503, content={"detail": str(exc)})

    handlers: dict[type[Exception], Callable[[Request, Exception], Any]] = {
        SequenceError: sequence_error,
        InvalidTransition: transition,
        NotFound: not_found,
        BenchBusy: busy,
        UnknownBench: unknown_bench,
        DatabaseUnavailable: unavailable,
    }
    for exc_type, handler in handlers.items():
        app.add_exception_handler(exc_type, handler)


# --- strict JSON: NaN and Infinity are not numbers a bench may be sent --------------------------

_NON_FINITE = re.compile(rb"-?\b(?:NaN|Infinity)\b")


def _refuse_constant(name: str) -> Any:
    raise ValueError(name)


def strict_json_loads(body: bytes) -> Any:
    """``json.loads`` that refuses ``NaN``, ``Infinity`` and ``-Infinity`` (not JSON numbers)."""
    doc = body.decode("utf-8", errors="replace")
    try:
        return json.loads(body, parse_constant=_refuse_constant)
    except ValueError as exc:
        if isinstance(exc, json.JSONDecodeError):
            raise
        match = _NON_FINITE.search(body)
        pos = match.start() if match else 0
        raise json.JSONDecodeError(
            f"{exc.args[0]} is not a valid JSON number; send a finite number", doc, pos
        ) from None


class StrictJSONRequest(Request):
    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            self._json = strict_json_loads(await self.body())
        return self._json


class StrictJSONRoute(APIRoute):
    """Route class of every router: JSON bodies parsed without NaN/Infinity."""

    def get_route_handler(self) -> Callable[[Request], Any]:
        handler = super().get_route_handler()

        async def strict_handler(request: Request) -> Response:
            result: Response = await handler(StrictJSONRequest(request.scope, request.receive))
            return result

        return strict_handler


async def json_invalid_handler(request: Request, exc: Exception) -> Response:
    """FastAPI's validation errors, with the JSON decoder's message as ``msg``."""
    assert isinstance(exc, RequestValidationError)
    items = []
    for err in exc.errors():
        item = {k: v for k, v in err.items() if k in ("loc", "msg", "type", "input", "ctx")}
        if err.get("type") == "json_invalid" and isinstance(err.get("ctx"), dict):
            item["msg"] = f"JSON decode error: {err['ctx'].get('error')}"
        items.append(json_safe(item))
    return JSONResponse(status_code=422, content={"detail": items})


# --- body size -------------------------------------------------------------------------------


#: requests no body can refuse: an abort with an oversized body is cut, not answered 413
UNREFUSABLE = re.compile(r"^/runs/[^/]+/abort$")


class BodyLimitMiddleware:
    """413 for a request body over ``max_bytes`` (by Content-Length, or counted while streaming).

    An abort (``UNREFUSABLE``) is never refused for its body: the app sees the first
    ``max_bytes`` of it and the rest is dropped.
    """

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def _truncated(self, scope: Scope, receive: Receive, send: Send) -> None:
        received = 0
        done = False

        async def capped_receive() -> Message:
            nonlocal received, done
            if done:
                return await receive()  # after the body: disconnect notices
            message = await receive()
            if message["type"] != "http.request":
                return message
            chunk = message.get("body", b"")
            keep = chunk[: max(self.max_bytes - received, 0)]
            received += len(chunk)
            more = bool(message.get("more_body", False))
            if more and received >= self.max_bytes:
                while more:  # read and drop the rest: memory stays bounded
                    rest = await receive()
                    more = rest["type"] == "http.request" and bool(rest.get("more_body", False))
            done = not more
            return {"type": "http.request", "body": keep, "more_body": more}

        await self.app(scope, capped_receive, send)

    def _message(self, size: str) -> bytes:
        return json.dumps(
            {
                "detail": f"request body is {size} bytes; the limit is {self.max_bytes} bytes "
                "(DRIVEBENCH_MAX_BODY_BYTES)"
            }
        ).encode()

    async def _reply_413(self, send: Send, size: str) -> None:
        body = self._message(size)
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                    (b"connection", b"close"),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        if scope.get("method") == "POST" and UNREFUSABLE.match(scope.get("path", "")):
            await self._truncated(scope, receive, send)
            return
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = 0
                if declared > self.max_bytes:
                    await self._reply_413(send, str(declared))
                    return
        received = 0
        replaced = False

        async def counting_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_bytes:
                    raise _BodyTooLarge
            return message

        async def replacing_send(message: Message) -> None:
            # the app turns a failed body read into its own error response: send 413 instead
            nonlocal replaced
            if received > self.max_bytes:
                if not replaced:
                    replaced = True
                    await self._reply_413(send, f"more than {self.max_bytes}")
                return
            await send(message)

        try:
            await self.app(scope, counting_receive, replacing_send)
        except _BodyTooLarge:
            if not replaced:
                await self._reply_413(send, f"more than {self.max_bytes}")


class _BodyTooLarge(Exception):
    pass
