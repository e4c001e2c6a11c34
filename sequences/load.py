"""Reading sequence documents: files, text, mappings, and the shipped library.

The only I/O of the package. YAML (a superset of JSON for our purposes) or JSON; a key given twice
in one mapping is an error (YAML would silently keep the last one).
"""

from __future__ import annotations

import json
import os
from collections.abc import Hashable, Mapping
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from sequences.errors import ErrorDetail, SequenceParseError, SequenceSchemaError
from sequences.models import Sequence

LIBRARY_DIR = "library"  # inside the ``sequences`` package (package data)


class _StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key given twice in one mapping."""


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> Any:
    seen: dict[Any, yaml.Node] = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        if not isinstance(key, Hashable):  # ``{{a: 1}: 2}``: what SafeLoader says, not a TypeError
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping",
                node.start_mark,
                "found unhashable key",
                key_node.start_mark,
            )
        if key in seen:
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping",
                node.start_mark,
                f"found the key {key!r} twice (first at line {seen[key].start_mark.line + 1})",
                key_node.start_mark,
            )
        seen[key] = key_node
    return loader.construct_mapping(node, deep=deep)


_StrictLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG,
    _construct_mapping,
)


def parse_text(text: str, source: str = "<text>") -> Any:
    """The data of a YAML or JSON document (JSON when it starts with ``{``)."""
    try:
        if text.lstrip().startswith("{"):
            return json.loads(text)
        return yaml.load(text, Loader=_StrictLoader)  # a SafeLoader subclass
    except json.JSONDecodeError as exc:
        raise SequenceParseError(
            f"{source}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}",
            [ErrorDetail(type="parse", msg=f"line {exc.lineno} column {exc.colno}: {exc.msg}")],
        ) from exc
    except yaml.YAMLError as exc:
        text = str(exc)
        mark = getattr(exc, "problem_mark", None)
        if isinstance(exc, yaml.MarkedYAMLError) and mark is not None:
            text = f"line {mark.line + 1} column {mark.column + 1}: {exc.problem}"
        raise SequenceParseError(
            f"{source}: not valid YAML: {text}", [ErrorDetail(type="parse", msg=text)]
        ) from exc


def parse_sequence(data: Any, source: str = "sequence") -> Sequence:
    """A ``Sequence`` from already-parsed data (a mapping); ``SequenceSchemaError`` if invalid."""
    if isinstance(data, Sequence):
        return data
    if not isinstance(data, Mapping):
        raise SequenceSchemaError(
            f"{source}: a sequence is a mapping with name, version and steps, "
            f"not {type(data).__name__}",
            [ErrorDetail(type="model_type", msg="the document is not a mapping", value=data)],
        )
    try:
        return Sequence.model_validate(dict(data))
    except ValidationError as exc:
        raise SequenceSchemaError.from_pydantic(exc, source) from exc


def load_sequence(source: str | os.PathLike[str] | Mapping[str, Any] | Sequence) -> Sequence:
    """Load a sequence from a path, from YAML/JSON text, or from a mapping.

    A ``str`` is text when it contains a line break or starts with ``{``, a path otherwise.
    Raises ``SequenceParseError`` (unreadable) or ``SequenceSchemaError`` (not the language).
    """
    if isinstance(source, Sequence | Mapping):
        return parse_sequence(source)
    if isinstance(source, str) and ("\n" in source or source.lstrip().startswith("{")):
        return parse_sequence(parse_text(source), "sequence text")
    path = Path(source)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SequenceParseError(
            f"{path}: cannot read the sequence file: {exc.strerror or exc}",
            [ErrorDetail(type="file", msg=f"cannot read {path}", value=str(path))],
        ) from exc
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SequenceParseError(
                f"{path}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}",
                [ErrorDetail(type="parse", msg=f"line {exc.lineno}: {exc.msg}")],
            ) from exc
    else:
        data = parse_text(text, str(path))
    return parse_sequence(data, str(path))


def _library_root() -> Traversable:
    return resources.files("sequences").joinpath(LIBRARY_DIR)


def library_names() -> list[str]:
    """Names (file stems) of the sequences shipped in ``sequences/library/``, sorted."""
    root = _library_root()
    return sorted(p.name.removesuffix(".yaml") for p in root.iterdir() if p.name.endswith(".yaml"))


def library_text(name: str) -> str:
    """The YAML source of library sequence ``name`` (``KeyError`` naming the choices)."""
    names = library_names()
    if name not in names:
        raise KeyError(f"no library sequence {name!r}; there are: {', '.join(names)}")
    return _library_root().joinpath(f"{name}.yaml").read_text(encoding="utf-8")


def library_sequence(name: str) -> Sequence:
    return parse_sequence(
        parse_text(library_text(name), f"library/{name}.yaml"), f"library/{name}.yaml"
    )


def library() -> dict[str, Sequence]:
    """Every shipped sequence, loaded, by name."""
    return {name: library_sequence(name) for name in library_names()}
