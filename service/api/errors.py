"""Domain errors -> HTTP status codes, in one place (STYLE 7).

Every error body has the same shape as FastAPI's validation errors: ``{"detail": ...}`` where
``detail`` is a message or a list of ``{"loc", "msg", "type"}`` items naming the field.

* ``SequenceError`` (the sequence does not fit the language or the bench) -> 422 with details
* ``InvalidTransition`` (a run state change the table refuses) -> 409
* ``NotFound`` (store), ``UnknownBench`` -> 404; ``BenchBusy`` (``start: "now"`` on a busy bench)
  -> 409
* ``ApprovalRequired`` (an unapproved or changed sequence on a bench that requires approval),
  ``ReviewRefused`` (a review step the state does not allow), ``RunReleased`` (a change to a
  released run) -> 409
* ``CalibrationExpired`` (a start on a bench whose sensor is past due, policy ``refuse``) -> 409;
  ``InvalidSensor`` (a sensor registration with a value it cannot have) -> 422
* ``DatabaseUnavailable`` while serving -> 503
* a body over the limit -> 413 (``BodyLimitMiddleware``), NaN/Infinity in JSON -> 422
* text that is not text (a NUL, a lone surrogate, bytes that are not UTF-8) anywhere in a JSON
  body or a query or path parameter, or a body nested deeper than ``MAX_JSON_DEPTH`` -> 422
  naming the field (``StrictJSONRoute``); an abort's body is never read this way

Every refusal's message also goes into the request's audit row (``service.api.auth``).
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Callable
from typing import Any

from fastapi import FastAPI, HTTPException, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from sequences import SequenceError
from service.api.auth import note_refusal
from service.api.yamlbody import YamlBodyError, is_yaml, yaml_loads
from service.jsonsafe import json_safe
from service.runs.operations import BenchBusy
from service.runs.states import InvalidTransition
from service.store.errors import (
    ApprovalRequired,
    DatabaseUnavailable,
    NotFound,
    ReviewRefused,
    RunReleased,
)
from service.store.sensors import CalibrationExpired, InvalidSensor

log = logging.getLogger(__name__)


class UnknownBench(Exception):
    """A request named a bench no process has registered (404, like a stored sequence id that
    does not exist: the request is well formed, what it names is not there)."""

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
    async def sequence_error(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, SequenceError)
        items = sequence_error_items(exc)
        note_refusal(request, _summary(items))
        return JSONResponse(status_code=422, content={"detail": items})

    async def transition(request: Request, exc: Exception) -> Response:
        note_refusal(request, str(exc))
        return JSONResponse(status_code=409, content={"detail": str(exc)})

    async def not_found(request: Request, exc: Exception) -> Response:
        note_refusal(request, str(exc))
        return JSONResponse(status_code=404, content={"detail": str(exc)})

    async def busy(request: Request, exc: Exception) -> Response:
        note_refusal(request, str(exc))
        return JSONResponse(status_code=409, content={"detail": str(exc)})

    async def conflict(request: Request, exc: Exception) -> Response:
        note_refusal(request, str(exc))
        return JSONResponse(status_code=409, content={"detail": str(exc)})

    async def invalid_sensor(request: Request, exc: Exception) -> Response:
        note_refusal(request, str(exc))
        return JSONResponse(status_code=422, content={"detail": str(exc)})

    async def unknown_bench(request: Request, exc: Exception) -> Response:
        note_refusal(request, str(exc))
        return JSONResponse(status_code=404, content={"detail": str(exc)})

    async def unavailable(request: Request, exc: Exception) -> Response:
        log.error("%s", exc)
        note_refusal(request, str(exc))
        return JSONResponse(status_code=503, content={"detail": str(exc)})

    async def http_error(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, StarletteHTTPException)
        if not getattr(request.state, "audit_detail", None):
            detail = exc.detail
            note_refusal(request, detail if isinstance(detail, str) else _summary(detail))
        return await http_exception_handler(request, exc)

    handlers: dict[type[Exception], Callable[[Request, Exception], Any]] = {
        SequenceError: sequence_error,
        InvalidTransition: transition,
        NotFound: not_found,
        BenchBusy: busy,
        ApprovalRequired: conflict,
        ReviewRefused: conflict,
        RunReleased: conflict,
        CalibrationExpired: busy,  # 409: the bench cannot run it now (a sensor is past due)
        InvalidSensor: invalid_sensor,
        UnknownBench: unknown_bench,
        DatabaseUnavailable: unavailable,
        StarletteHTTPException: http_error,
    }
    for exc_type, handler in handlers.items():
        app.add_exception_handler(exc_type, handler)
    declare_text_rule(app)


# --- the OpenAPI document says what StrictJSONRoute enforces --------------------------------------

#: what every free text field of a request matches (``StrictJSONRoute`` refuses a NUL; a lone
#: surrogate is not a Unicode character, so no JSON Schema string holds one)
TEXT_PATTERN = "^[^\\u0000]*$"


def declare_text_rule(app: FastAPI) -> None:
    """``TEXT_PATTERN`` on every string of the requests' schemas (parameters and bodies) that has
    no pattern, enumeration or format of its own, in the app's OpenAPI document."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        first = app.openapi_schema is None
        schema = build()
        if first:
            _declare_text(schema)
            _declare_yaml(schema)
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def _declare_yaml(document: dict[str, Any]) -> None:
    """The routes that take a sequence take ``application/yaml`` with the JSON body's schema."""
    for method, path in YAML_ROUTES:
        operation = document.get("paths", {}).get(path, {}).get(method.lower())
        content = (operation or {}).get("requestBody", {}).get("content", {})
        if "application/json" in content:
            content["application/yaml"] = dict(content["application/json"])


def _declare_text(document: dict[str, Any]) -> None:
    components = document.get("components", {}).get("schemas", {})
    todo: list[Any] = []
    for item in document.get("paths", {}).values():
        for operation in item.values():
            if not isinstance(operation, dict):
                continue
            todo += [p.get("schema") for p in operation.get("parameters", [])]
            for media in operation.get("requestBody", {}).get("content", {}).values():
                todo.append(media.get("schema"))
    seen: set[str] = set()
    while todo:
        node = todo.pop()
        if isinstance(node, list):
            todo += node
            continue
        if not isinstance(node, dict):
            continue
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/components/schemas/"):
            name = ref.rsplit("/", 1)[1]
            if name not in seen:
                seen.add(name)
                todo.append(components.get(name))
        if node.get("type") == "string" and not {"pattern", "enum", "const", "format"} & set(node):
            node["pattern"] = TEXT_PATTERN
        for key in ("properties", "patternProperties", "$defs"):
            if isinstance(node.get(key), dict):
                todo += list(node[key].values())
        for key in ("items", "additionalProperties", "anyOf", "oneOf", "allOf", "prefixItems"):
            if key in node:
                todo.append(node[key])


def _summary(items: Any) -> str:
    """A 422's problems in one line (for the audit row)."""
    if not isinstance(items, list):
        return str(items)
    texts = []
    for item in items[:5]:
        if isinstance(item, dict):
            loc = ".".join(str(p) for p in item.get("loc", []))
            texts.append(f"{loc}: {item.get('msg', '')}")
    more = f" (and {len(items) - 5} more)" if len(items) > 5 else ""
    return "; ".join(texts) + more


# --- strict JSON: NaN and Infinity are not numbers a bench may be sent --------------------------

_NON_FINITE = re.compile(rb"-?\b(?:NaN|Infinity)\b")

#: deeper than this, a body is refused (a sequence document nests about 7 levels)
MAX_JSON_DEPTH = 32


def _refuse_constant(name: str) -> Any:
    raise ValueError(name)


def strict_json_loads(body: bytes) -> Any:
    """``json.loads`` that refuses ``NaN``, ``Infinity`` and ``-Infinity`` (not JSON numbers),
    bytes that are not UTF-8 and nesting too deep to parse; every refusal a ``JSONDecodeError``
    (API: 422) saying what is wrong and where."""
    doc = body.decode("utf-8", errors="replace")
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise json.JSONDecodeError(
            f"the body is not UTF-8 text (byte {exc.start}: {body[exc.start : exc.start + 1]!r})",
            doc,
            exc.start,
        ) from None
    try:
        return json.loads(text, parse_constant=_refuse_constant)
    except RecursionError:
        raise json.JSONDecodeError(
            f"nested too deeply (a body may nest at most {MAX_JSON_DEPTH} levels)", doc, 0
        ) from None
    except ValueError as exc:
        if isinstance(exc, json.JSONDecodeError):
            raise
        match = _NON_FINITE.search(body)
        pos = match.start() if match else 0
        raise json.JSONDecodeError(
            f"{exc.args[0]} is not a valid JSON number; send a finite number", doc, pos
        ) from None


# --- text that is not text ---------------------------------------------------------------------

_NOT_TEXT = re.compile("[\x00\ud800-\udfff]")


def _text_problem(text: str) -> str | None:
    """Why ``text`` cannot be stored as text (PostgreSQL refuses NUL; a lone surrogate is not
    Unicode, and is not UTF-8), or None."""
    found = _NOT_TEXT.search(text)
    if found is None:
        return None
    char, at = found.group(), found.start()
    if char == "\x00":
        return f"contains a NUL character (U+0000) at position {at}; text may not contain NUL"
    return (
        f"contains a lone surrogate (U+{ord(char):04X}) at position {at}: not valid Unicode; "
        "send the character itself or a complete surrogate pair"
    )


def bad_text(value: Any, loc: tuple[str | int, ...]) -> list[dict[str, Any]]:
    """Every string (object keys too) in a parsed JSON value that is not storable text, and
    every place nested deeper than ``MAX_JSON_DEPTH``, as 422 items naming the field."""
    items: list[dict[str, Any]] = []
    stack: list[tuple[Any, tuple[str | int, ...], int]] = [(value, loc, 0)]
    while stack:
        item, where, depth = stack.pop()
        if isinstance(item, str):
            why = _text_problem(item)
            if why is not None:
                name = next((p for p in reversed(where) if isinstance(p, str)), "body")
                items.append(
                    {"loc": list(where), "msg": f"{name}: {why}", "type": "string_not_text"}
                )
            continue
        if not isinstance(item, dict | list):
            continue
        if depth >= MAX_JSON_DEPTH:
            items.append(
                {
                    "loc": list(where),
                    "msg": f"nested deeper than {MAX_JSON_DEPTH} levels",
                    "type": "too_deep",
                }
            )
            continue
        if isinstance(item, dict):
            for key, child in item.items():
                why = _text_problem(key)
                if why is not None:
                    items.append(
                        {"loc": [*where, "(key)"], "msg": f"a key {why}", "type": "string_not_text"}
                    )
                    continue
                stack.append((child, (*where, key), depth + 1))
        else:
            stack.extend((child, (*where, i), depth + 1) for i, child in enumerate(item))
    items.sort(key=lambda i: [str(p) for p in i["loc"]])
    return items


def _refuse_items(items: list[dict[str, Any]]) -> HTTPException:
    return HTTPException(status_code=422, detail=items)


class StrictJSONRequest(Request):
    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            value = strict_json_loads(await self.body())
            problems = bad_text(value, ("body",))
            if problems:
                raise _refuse_items(problems)
            self._json = value
        return self._json


#: the routes that take a sequence, and so a YAML body too (``service.api.yamlbody``)
YAML_ROUTES: frozenset[tuple[str, str]] = frozenset(
    ("POST", path) for path in ("/runs", "/sequences", "/sequences/validate", "/sequences/preview")
)


async def _as_json(request: StrictJSONRequest) -> StrictJSONRequest:
    """A YAML body as the JSON request it denotes, after the same text checks as JSON."""
    raw = await request.body()
    if not raw.strip():
        return request
    try:
        value = yaml_loads(raw)
    except YamlBodyError as exc:
        raise _refuse_items(exc.items) from None
    problems = bad_text(value, ("body",))
    if problems:
        raise _refuse_items(problems)
    headers = [(k, v) for k, v in request.scope["headers"] if k.lower() != b"content-type"]
    scope = {**request.scope, "headers": [*headers, (b"content-type", b"application/json")]}
    converted = StrictJSONRequest(scope, request.receive)
    converted._body = raw
    converted._json = value
    return converted


class StrictJSONRoute(APIRoute):
    """Route class of every router: JSON bodies parsed without NaN/Infinity, and text in the
    body and the parameters that is text (``bad_text``); on the routes that take a sequence
    (``YAML_ROUTES``), a YAML body too."""

    def get_route_handler(self) -> Callable[[Request], Any]:
        handler = super().get_route_handler()
        takes_yaml = any((m, self.path) in YAML_ROUTES for m in self.methods or ())

        async def strict_handler(request: Request) -> Response:
            problems = bad_text(dict(request.path_params), ("path",))
            for key, value in request.query_params.multi_items():
                problems += bad_text({key: value}, ("query",))
            if problems:
                raise _refuse_items(problems)
            strict = StrictJSONRequest(request.scope, request.receive)
            if takes_yaml and is_yaml(request.headers.get("content-type")):
                strict = await _as_json(strict)
            result: Response = await handler(strict)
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
            item.pop("input", None)  # the body as received: it may not be text
        items.append(json_safe(item))
    note_refusal(request, _summary(items))
    return JSONResponse(status_code=422, content={"detail": items})


# --- body size -------------------------------------------------------------------------------


#: requests no body can refuse: an abort or a bench stop with an oversized body is cut, not
#: answered 413
UNREFUSABLE = re.compile(r"^/(?:runs/[^/]+/abort|benches/[^/]+/stop)$")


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
