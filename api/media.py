"""The media types the routes accept: JSON bodies, and merge patches for PATCH."""

from __future__ import annotations

from fastapi import Depends, HTTPException, Request

MERGE_PATCH = "application/merge-patch+json"
JSON_TYPES = frozenset({"application/json", MERGE_PATCH})
BODY_METHODS = frozenset({"POST", "PUT", "PATCH"})


def _media(request: Request) -> str:
    return request.headers.get("content-type", "").split(";")[0].strip().lower()


def _has_body(request: Request) -> bool:
    length = request.headers.get("content-length")
    return "transfer-encoding" in request.headers or (length is not None and length != "0")


async def require_json(request: Request) -> None:
    """A body, when there is one, must be JSON: anything else is 415, not a confusing 422."""
    if request.method in BODY_METHODS and _has_body(request) and _media(request) not in JSON_TYPES:
        raise HTTPException(
            415, f"send JSON (application/json), not {_media(request) or 'nothing'}"
        )


async def require_merge_patch(request: Request) -> None:
    """Refuse a body that is neither a merge patch nor plain JSON (before parsing it)."""
    if _media(request) not in JSON_TYPES:
        raise HTTPException(
            415, f"send the patch as {MERGE_PATCH}, not {_media(request) or 'nothing'}"
        )


JSON_ONLY = [Depends(require_json)]
MERGE_PATCH_ONLY = [Depends(require_merge_patch)]
