"""YAML request bodies (``Content-Type: application/yaml``) wherever a sequence is accepted: the
README's promise that a sequence file can be POSTed as it is.

The YAML becomes the JSON value it denotes and goes through the same checks as a JSON body
(``service.api.errors``: text that is text, depth, then the route's own validation); the body
limit applies before anything is parsed. YAML's extras that JSON has no word for are refused
with 422 naming the place: anchors and aliases (a few bytes can expand into gigabytes), tags
that build other types (dates, binary, sets), keys that are not text, a key given twice, NaN and
infinities.
"""

from __future__ import annotations

import math
from datetime import date
from typing import Any

import yaml

from sequences.load import _StrictLoader

#: the media types read as YAML (``application/yaml`` is RFC 9512's)
YAML_MEDIA_TYPES = frozenset({"application/yaml", "application/x-yaml", "text/yaml", "text/x-yaml"})


class YamlBodyError(ValueError):
    """The body is not YAML the service takes; ``items`` are 422 items naming the place."""

    def __init__(self, items: list[dict[str, Any]]) -> None:
        super().__init__("; ".join(str(i["msg"]) for i in items))
        self.items = items


class _BodyLoader(_StrictLoader):
    """The library's loader (a key twice is an error) without anchors and aliases."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, "aliases (*name) are not accepted in a request body", event.start_mark
            )
        event = self.peek_event()
        anchor = getattr(event, "anchor", None)
        if anchor is not None:
            msg = f"anchors (&{anchor}) are not accepted in a request body"
            raise yaml.composer.ComposerError(None, None, msg, event.start_mark)
        return super().compose_node(parent, index)


def media_type(content_type: str | None) -> str:
    return (content_type or "").split(";", 1)[0].strip().lower()


def is_yaml(content_type: str | None) -> bool:
    return media_type(content_type) in YAML_MEDIA_TYPES


def _item(loc: list[str | int], msg: str, kind: str = "yaml_invalid") -> dict[str, Any]:
    return {"loc": loc, "msg": msg, "type": kind}


def yaml_loads(body: bytes) -> Any:
    """The JSON value of a YAML body; ``YamlBodyError`` saying what is wrong and where."""
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as exc:
        msg = f"the body is not UTF-8 text (byte {exc.start}: {body[exc.start : exc.start + 1]!r})"
        raise YamlBodyError([_item(["body"], msg)]) from None
    try:
        value = yaml.load(text, Loader=_BodyLoader)  # a SafeLoader subclass
    except RecursionError:
        raise YamlBodyError([_item(["body"], "YAML nested too deeply to parse")]) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1} column {mark.column + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise YamlBodyError([_item(["body"], f"YAML: {where}{problem}")]) from None
    problems = _not_json(value)
    if problems:
        raise YamlBodyError(problems)
    return value


def _not_json(value: Any) -> list[dict[str, Any]]:
    """Every place in a loaded YAML value that has no JSON meaning (iteratively: no recursion
    limit, whatever the depth; the depth itself is judged afterwards like a JSON body's)."""
    items: list[dict[str, Any]] = []
    stack: list[tuple[Any, list[str | int]]] = [(value, ["body"])]
    while stack:
        node, loc = stack.pop()
        if isinstance(node, dict):
            for key, child in node.items():
                if not isinstance(key, str):
                    items.append(
                        _item(
                            [*loc, "(key)"],
                            f"a key must be text, not {type(key).__name__} {key!r}; quote it",
                            "yaml_not_json",
                        )
                    )
                    continue
                stack.append((child, [*loc, key]))
        elif isinstance(node, list):
            stack.extend((child, [*loc, i]) for i, child in enumerate(node))
        elif isinstance(node, bool) or node is None or isinstance(node, str | int):
            continue
        elif isinstance(node, float):
            if not math.isfinite(node):
                msg = f"{node} is not a number a bench may be sent; send a finite number"
                items.append(_item(loc, msg, "yaml_not_json"))
        else:
            what = "a date" if isinstance(node, date) else type(node).__name__
            msg = f"{what} ({node!r}) has no JSON meaning; quote it to send text"
            items.append(_item(loc, msg[:300], "yaml_not_json"))
    items.sort(key=lambda i: [str(p) for p in i["loc"]])
    return items
