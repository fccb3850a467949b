"""Reading an import bundle without building the whole of it as Python objects.

simdjson parses the document into a compact index in one pass (a 70 MiB,
100,000-node bundle in about 0.2 s); each node becomes Python objects, and
is validated, only when the import reaches it.  Building the whole bundle
as dicts at once took 1.6 GB; an event-streaming parser took 7 s in its
Python loop.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import simdjson
from pydantic import TypeAdapter, ValidationError

from lom.device_types import DeviceTypeExport
from lom.errors import Invalid, LimitExceeded, Malformed, from_validation
from lom.node import NodeCreate
from lom.transfer import MAX_IMPORT_NODES

TOP_LEVEL = frozenset({"device_types", "nodes"})
_DEVICE_TYPES = TypeAdapter(list[DeviceTypeExport])


def read_bundle(data: bytes) -> tuple[list[DeviceTypeExport], Iterator[NodeCreate]]:
    """The bundle's device types, and an iterator over its nodes (validated lazily)."""
    parser = simdjson.Parser()
    try:
        document = parser.parse(data)
    except (ValueError, RuntimeError) as exc:  # simdjson's parse errors
        raise Malformed(f"the body is not JSON: {exc}") from exc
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
    return device_types, _nodes(parser, nodes)


def _python(value: Any) -> Any:
    if isinstance(value, simdjson.Object):
        return value.as_dict()
    if isinstance(value, simdjson.Array):
        return value.as_list()
    return value


def _nodes(parser: simdjson.Parser, nodes: Any) -> Iterator[NodeCreate]:
    """``parser`` owns the parsed document: holding it here keeps it alive while we iterate."""
    for i, item in enumerate(nodes):
        if i >= MAX_IMPORT_NODES:
            raise LimitExceeded(
                f"a bundle holds at most {MAX_IMPORT_NODES:,} nodes", loc=("nodes",)
            )
        try:
            yield NodeCreate.model_validate(_python(item))
        except ValidationError as exc:
            raise from_validation(exc, ("nodes", i)) from exc
