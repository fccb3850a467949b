"""The OpenAPI document made whole: the schemas routes declare inline, with their ``$defs``,
moved into ``components/schemas`` where every reference can find them.

A route that spells its body in ``openapi_extra`` (a merge patch, the import
bundle, the problem document) gives pydantic's ``model_json_schema()``:
its nested models sit under a ``$defs`` of its own and are referenced as
``#/$defs/Name``, a pointer that names nothing from the document's root.
Validators stop there, and so do ReDoc and client generators.  :func:`whole`
moves each such definition into ``components/schemas`` (keeping one that is
already there under that name: the same model, as FastAPI named it) and
points every reference at it, a discriminator's mapping included.
"""

from __future__ import annotations

from typing import Any, Final

from fastapi import FastAPI

LOCAL: Final = "#/$defs/"
COMPONENTS: Final = "#/components/schemas/"


def whole(document: dict[str, Any]) -> dict[str, Any]:
    """``document`` (changed in place) with every ``$defs`` hoisted and its references moved."""
    schemas = document.setdefault("components", {}).setdefault("schemas", {})
    hoisted: dict[str, Any] = {}

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            for name, schema in node.pop("$defs", {}).items():
                hoisted.setdefault(name, schema)
            for key, value in node.items():  # a $ref, or a discriminator's mapping
                if isinstance(value, str) and value.startswith(LOCAL):
                    node[key] = COMPONENTS + value.removeprefix(LOCAL)
                else:
                    walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)

    walk(document)
    while hoisted:  # a hoisted schema may hold $defs of its own
        name, schema = hoisted.popitem()
        walk(schema)
        schemas.setdefault(name, schema)
    return document


def serve_whole(app: FastAPI) -> None:
    """Make ``app.openapi()`` answer the document :func:`whole` made (built once)."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = whole(build())
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
