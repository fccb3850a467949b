"""Reading an import bundle as a stream, so a 100,000-node site never sits in memory whole.

Two passes over the (seekable) source: the first walks the parser's events
to check the top-level keys and collect the device types; the second yields
the nodes one at a time, each validated as it comes.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, BinaryIO

import ijson
from pydantic import TypeAdapter, ValidationError

from lom.device_types import DeviceTypeExport
from lom.errors import Invalid, LimitExceeded, Malformed, from_validation
from lom.node import NodeCreate
from lom.transfer import MAX_IMPORT_NODES

TOP_LEVEL = frozenset({"device_types", "nodes"})
_DEVICE_TYPES = TypeAdapter(list[DeviceTypeExport])


def read_bundle(source: BinaryIO) -> tuple[list[DeviceTypeExport], Iterator[NodeCreate]]:
    """The bundle's device types, and an iterator over its nodes (validated lazily)."""
    device_types, has_nodes = _first_pass(source)
    if not has_nodes:
        return device_types, iter(())
    source.seek(0)
    return device_types, _nodes(source)


def _first_pass(source: BinaryIO) -> tuple[list[DeviceTypeExport], bool]:
    builder: Any = None
    found: list[Any] | None = None
    has_nodes = False
    seen: set[str] = set()
    events = ijson.parse(source, use_float=True)
    try:
        first = next(events, None)
        if first is None or first[1] != "start_map":
            raise Invalid("a bundle is a JSON object with nodes and device_types", loc=())
        for prefix, event, value in events:
            if prefix == "" and event == "map_key":
                if value not in TOP_LEVEL:
                    raise Invalid("Extra inputs are not permitted", loc=(value,))
                if value in seen:
                    raise Invalid(f"{value!r} appears twice", loc=(value,))
                seen.add(value)
                continue
            if prefix == "nodes" and event in (
                "start_array",
                "start_map",
                "string",
                "number",
                "boolean",
                "null",
                "integer",
                "double",
            ):
                if event != "start_array":
                    raise Invalid("Input should be a valid list", loc=("nodes",))
                has_nodes = True
            if prefix == "device_types" or prefix.startswith("device_types."):
                if builder is None:
                    builder = ijson.ObjectBuilder()
                builder.event(event, value)
                if prefix == "device_types" and event in (
                    "end_array",
                    "end_map",
                    "string",
                    "number",
                    "null",
                    "boolean",
                ):
                    found = builder.value
    except ijson.JSONError as exc:
        raise Malformed(f"the body is not JSON: {exc}") from exc
    if builder is not None and found is None:
        found = builder.value
    try:
        return _DEVICE_TYPES.validate_python(found if found is not None else []), has_nodes
    except ValidationError as exc:
        raise from_validation(exc, ("device_types",)) from exc


def _nodes(source: BinaryIO) -> Iterator[NodeCreate]:
    for i, item in enumerate(ijson.items(source, "nodes.item", use_float=True)):
        if i >= MAX_IMPORT_NODES:
            raise LimitExceeded(
                f"a bundle holds at most {MAX_IMPORT_NODES:,} nodes", loc=("nodes",)
            )
        try:
            yield NodeCreate.model_validate(item)
        except ValidationError as exc:
            raise from_validation(exc, ("nodes", i)) from exc
