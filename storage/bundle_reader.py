"""Reading an import bundle without building the whole of it as Python objects.

simdjson parses the document into a compact index in one pass (a 70 MiB,
100,000-node bundle in about 0.2 s); each node becomes Python objects, and
is validated, only when the import reaches it.  Building the whole bundle
as dicts at once took 1.6 GB; an event-streaming parser took 7 s in its
Python loop.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import simdjson
from pydantic import TypeAdapter, ValidationError

from lom.bundle import MAX_IMPORT_NODES
from lom.device_types import DeviceTypeExport
from lom.errors import Invalid, LimitExceeded, Malformed, from_validation
from lom.node import NodeCreate

TOP_LEVEL = frozenset({"device_types", "nodes"})
_DEVICE_TYPES = TypeAdapter(list[DeviceTypeExport])


def read_bundle(data: bytes) -> tuple[list[DeviceTypeExport], NodeStream]:
    """The bundle's device types, and its nodes (validated as they are iterated)."""
    parser = simdjson.Parser()
    try:
        document = parser.parse(data)
    except (ValueError, RuntimeError) as exc:  # simdjson's parse errors
        located = _located(data)
        if located is None:
            raise Malformed(f"the bundle is not JSON: {exc}") from exc
        offset, why = located
        raise Malformed(f"the bundle is not JSON: {why}", extra={"byte_offset": offset}) from exc
    if not isinstance(document, simdjson.Object):
        raise Invalid("a bundle is a JSON object with nodes and device_types", loc=())
    seen: set[str] = set()
    for key in document.keys():  # noqa: SIM118 - keys() lists a repeated key each time
        if key not in TOP_LEVEL:
            raise Invalid("Extra inputs are not permitted", loc=(key,))
        if key in seen:
            raise Invalid(f"{key!r} appears twice", loc=(key,))
        seen.add(key)
    try:
        device_types = _DEVICE_TYPES.validate_python(_python(document.get("device_types", [])))
    except ValidationError as exc:
        raise from_validation(exc, ("device_types",)) from exc
    nodes: Any = document.get("nodes", [])
    if not isinstance(nodes, simdjson.Array | list):
        raise Invalid("Input should be a valid list", loc=("nodes",))
    return device_types, NodeStream(parser, nodes)


def _located(data: bytes) -> tuple[int, str] | None:
    """Where ``data`` stops being JSON, in bytes, and why; None if Python's parser takes it.

    simdjson says what is wrong (``TAPE_ERROR``) but not where; Python's own parser
    does.  It runs only on a document already refused, and keeps nothing it parses
    (every object and number is dropped as soon as it is read).
    """
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        return exc.start, f"not UTF-8 at byte {exc.start}"
    try:
        json.loads(text, object_pairs_hook=_drop, parse_float=_drop, parse_int=_drop)
    except json.JSONDecodeError as exc:
        offset = len(text[: exc.pos].encode())
        if not text[exc.pos :].strip():
            return offset, f"it ends at byte {offset}, before the document does (cut short?)"
        return offset, f"{exc.msg} at byte {offset} (line {exc.lineno}, column {exc.colno})"
    except RecursionError:  # nested deeper than Python's parser goes: simdjson's word stands
        return None
    return None


def _drop(_: object) -> None:
    return None


def _python(value: Any) -> Any:
    if isinstance(value, simdjson.Object):
        return value.as_dict()
    if isinstance(value, simdjson.Array):
        return value.as_list()
    return value


class NodeStream:
    """The bundle's nodes, each validated as iteration reaches it; ``len()`` counts them
    without building any."""

    def __init__(self, parser: simdjson.Parser, nodes: Any) -> None:
        self._parser = parser  # it owns the parsed document: held, it stays alive
        self._nodes = nodes

    def __len__(self) -> int:
        return len(self._nodes)

    def __iter__(self) -> Iterator[NodeCreate]:
        for i, item in enumerate(self._nodes):
            if i >= MAX_IMPORT_NODES:
                raise LimitExceeded(
                    f"a bundle holds at most {MAX_IMPORT_NODES:,} nodes", loc=("nodes",)
                )
            try:
                yield NodeCreate.model_validate(_python(item))
            except ValidationError as exc:
                raise from_validation(exc, ("nodes", i)) from exc
