"""The OpenAPI document: its operation ids, its shared components, and the schemas routes
declare inline, with their ``$defs``, moved into ``components/schemas`` where every
reference can find them.

Operation ids are the endpoint's name in lower camel case (``get_node`` gives
``getNode``), chosen here and nowhere else: clients generated from the document
name their functions after them.

A route that spells its body in ``openapi_extra`` (a merge patch, the import
bundle, the problem document) gives pydantic's ``model_json_schema()``:
its nested models sit under a ``$defs`` of its own and are referenced as
``#/$defs/Name``, a pointer that names nothing from the document's root.
Validators stop there, and so do ReDoc and client generators.  :func:`whole`
moves each such definition into ``components/schemas`` (keeping one that is
already there under that name: the same model, as FastAPI named it) and
points every reference at it, a discriminator's mapping included.

A ``const`` (pydantic's spelling of a one-value ``Literal``, as in a run's
``"speed": "max"``) becomes the one-value ``enum`` it means: generators such as
openapi-python-client parse an ``anyOf`` holding a ``const`` wrongly (every value
but the constant is refused) and an ``enum`` rightly.
"""

from __future__ import annotations

from typing import Any, Final

from fastapi import FastAPI
from fastapi.routing import APIRoute
from pydantic import BaseModel

LOCAL: Final = "#/$defs/"
COMPONENTS: Final = "#/components/schemas/"


def operation_id(route: APIRoute) -> str:
    """``get_node`` -> ``getNode``: FastAPI's ``generate_unique_id_function``."""
    first, *rest = route.name.split("_")
    return first + "".join(word.capitalize() for word in rest)


_COMPONENTS: dict[str, type[BaseModel]] = {}
"""The models :func:`component` referenced, by name: :func:`serve_whole` puts their schemas in."""


def component(model: type[BaseModel]) -> dict[str, str]:
    """A reference to ``model``'s schema in ``components/schemas``: a schema a route spells by
    hand (a problem, a merge patch) is written once, not copied into every operation."""
    if _COMPONENTS.setdefault(model.__name__, model) is not model:
        raise ValueError(f"two models are named {model.__name__}")
    return {"$ref": COMPONENTS + model.__name__}


def whole(document: dict[str, Any]) -> dict[str, Any]:
    """``document`` (changed in place) with every ``$defs`` hoisted and its references moved."""
    schemas = document.setdefault("components", {}).setdefault("schemas", {})
    hoisted: dict[str, Any] = {}

    def walk(node: Any) -> None:
        if isinstance(node, dict):
            for name, schema in node.pop("$defs", {}).items():
                hoisted.setdefault(name, schema)
            if "const" in node and not isinstance(node["const"], dict | list):
                node["enum"] = [node.pop("const")]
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
    """Make ``app.openapi()`` answer the document :func:`whole` made (built once), with the
    schemas :func:`component` referenced in ``components/schemas``."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            document = build()
            schemas = document.setdefault("components", {}).setdefault("schemas", {})
            for name, model in _COMPONENTS.items():
                schemas[name] = model.model_json_schema(ref_template=COMPONENTS + "{model}")
            app.openapi_schema = whole(document)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
