"""Serving a node's document, or its LOM alone: the one response the route and the fast
path both give, with its ETag and 304 for a client whose copy is current."""

from __future__ import annotations

from typing import Literal

from starlette.responses import Response

from api.responses import document, matches, not_modified
from storage.runtime.loop.documents import DocumentSource

Part = Literal["node", "lom"]
"""The whole document, or its LOM (a byte slice of it: nothing is parsed)."""


async def respond(
    documents: DocumentSource, node_id: str, if_none_match: frozenset[str] | None, part: Part
) -> Response:
    """The node's document (or its LOM), or 304 when the client's copy is current."""
    found = await documents.get(node_id)
    if matches(found.etag, if_none_match):
        return not_modified(found.etag)
    return document(found.body if part == "node" else found.lom, found.etag)
