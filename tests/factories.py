"""Builders of request bodies and helpers that create things through the API."""

from __future__ import annotations

import base64
import hashlib
import itertools
from typing import Any

import httpx

_counter = itertools.count(1)


def unique(prefix: str = "n") -> str:
    return f"{prefix}-{next(_counter):05d}"


def edge(to: str, difficulty: float = 1.0, kind: str = "corridor", **extra: Any) -> dict[str, Any]:
    return {"to": to, "difficulty": difficulty, "kind": kind, **extra}


def nv(
    name: str, direction: str = "in", type_: str = "SNVT_switch", **extra: Any
) -> dict[str, Any]:
    return {"name": name, "direction": direction, "type": type_, **extra}


def block(name: str, *variables: dict[str, Any], **extra: Any) -> dict[str, Any]:
    return {"name": name, "network_variables": list(variables), **extra}


def node(node_id: str | None = None, **fields: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {"id": node_id or unique(), "name": fields.pop("name", "A node")}
    lom = fields.pop("lom", {})
    for key in ("edges", "features", "tags", "blocks"):
        if key in fields:
            value = fields.pop(key)
            target = {
                "edges": "adjacency",
                "features": "static_features",
                "tags": "dynamic_features",
                "blocks": "control",
            }[key]
            lom.setdefault(target, {})[key] = value
    if lom:
        doc["lom"] = lom
    doc.update(fields)
    return doc


def feature(guid: str | None = None, kind: str = "telephone", **extra: Any) -> dict[str, Any]:
    return {
        "guid": guid or unique("urn:test"),
        "kind": kind,
        "label": extra.pop("label", kind),
        **extra,
    }


def tag(tag_id: str | None = None, kind: str = "person", **extra: Any) -> dict[str, Any]:
    return {"tag": tag_id or unique("tag"), "kind": kind, **extra}


async def create(client: httpx.AsyncClient, **fields: Any) -> dict[str, Any]:
    response = await client.post("/nodes", json=node(**fields))
    assert response.status_code == 201, response.text
    return dict(response.json())


def artefact_body(
    model: str = "leg", version: str = "1.0.0", content: bytes = b'{"blocks": []}'
) -> dict[str, Any]:
    return {
        "model": model,
        "version": version,
        "media_type": "application/json",
        "content_base64": base64.b64encode(content).decode(),
    }


def sha256(content: bytes) -> str:
    return hashlib.sha256(content).hexdigest()


async def device_type(
    client: httpx.AsyncClient,
    name: str | None = None,
    version: str = "1.0.0",
    *,
    release: bool = True,
    **fields: Any,
) -> dict[str, Any]:
    name = name or unique("dt")
    response = await client.post("/device-types", json={"name": name, "version": version, **fields})
    assert response.status_code == 201, response.text
    if release:
        response = await client.post(f"/device-types/{name}/versions/{version}/release")
        assert response.status_code == 200, response.text
    return dict(response.json())


def problem_fields(response: httpx.Response) -> list[str]:
    """The fields a problem+json body names."""
    assert response.headers["content-type"].startswith("application/problem+json"), response.text
    body = response.json()
    return [e["field"] for e in body.get("errors", [])]


def wipe(database: Any) -> None:
    """Empty every table but the tokens (the test's client keeps its own)."""
    from sqlalchemy import delete

    from storage import orm

    with database.write() as s:
        for table in reversed(orm.Base.metadata.sorted_tables):
            if table.name != "api_tokens":
                s.execute(delete(table))


ELMA_LEGS = [f"elma-leg-{leg}" for leg in ("l1", "l2", "l3", "r1", "r2", "r3")]
"""The seeded robot's leg nodes."""


def report_legs(database: Any, position: float) -> None:
    """Every leg of the seeded robot reports ``position`` as its alpha angle, now, in one
    transaction of its own (as the simulation writes them)."""
    from datetime import timedelta

    from lom.access import SYSTEM
    from storage import values
    from storage.types import utcnow

    with database.write() as session:
        values.ingest(
            session,
            [values.Value(leg, "nvoAlphaPos", position) for leg in ELMA_LEGS],
            actor=SYSTEM,
            may_set=values.BOTH,
            source="sim",
            now=utcnow(),
            max_future=timedelta(0),
        )
