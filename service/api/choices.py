"""Choices in the OpenAPI document, fixed when the app is built: the bench ids (the configured
benches and those registered in the database then) become enums wherever a request names a bench
to act on or read (the request bodies, the ``/benches/{bench_id}`` paths), so Swagger offers them
instead of a free string. A filter (``GET /runs?bench=``) stays free: a bench with no runs is an
empty list, not an error. (The shipped library's names are an enum of the
request schemas already: ``service.api.schemas``.)

A bench registered later (a worker of another host) is still accepted: the API checks benches
against the database, the enum only lists what was known at start-up.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from fastapi import FastAPI

#: the request schemas' fields, and the parameters, that name a bench
BENCH_FIELDS: tuple[tuple[str, str], ...] = (("RunCreate", "bench"), ("SequenceCheck", "bench"))
BENCH_PARAMETERS = frozenset({"bench_id"})


def declare_bench_ids(app: FastAPI, bench_ids: Iterable[str]) -> None:
    """``enum`` of ``bench_ids`` on every bench field and parameter of the app's document."""
    choices = sorted(set(bench_ids))
    build = app.openapi

    def openapi() -> dict[str, Any]:
        first = app.openapi_schema is None
        schema = build()
        if first and choices:
            _declare(schema, choices)
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def _declare(document: dict[str, Any], choices: list[str]) -> None:
    components = document.get("components", {}).get("schemas", {})
    for name, field in BENCH_FIELDS:
        prop = components.get(name, {}).get("properties", {}).get(field)
        if isinstance(prop, dict):
            _enum(prop, choices)
    for item in document.get("paths", {}).values():
        for operation in item.values():
            if not isinstance(operation, dict):
                continue
            for parameter in operation.get("parameters", []):
                if parameter.get("name") in BENCH_PARAMETERS:
                    _enum(parameter.get("schema", {}), choices)


def _enum(schema: dict[str, Any], choices: list[str]) -> None:
    """On the string itself, or on the string branch of ``anyOf`` (an optional parameter)."""
    targets = [s for s in schema.get("anyOf", []) if s.get("type") == "string"] or [schema]
    for target in targets:
        target["enum"] = list(choices)
