"""The import/export document: ``{"nodes": [...], "device_types": [...]}``."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from lom.device_types import DeviceTypeExport
from lom.node import NodeCreate
from lom.types import Model

MAX_IMPORT_NODES = 1_000_000


class Bundle(Model):
    """Either list may be left out; each node has the shape ``GET /nodes/{id}`` returns."""

    device_types: list[DeviceTypeExport] = Field(default_factory=list)
    nodes: Annotated[list[NodeCreate], Field(max_length=MAX_IMPORT_NODES)] = Field(
        default_factory=list
    )


class ImportReport(Model):
    device_types: int
    device_type_versions: int
    performance_models: int
    nodes_created: int
    nodes_replaced: int
    edges: int
