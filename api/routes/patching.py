"""What every merge-patch route checks of its request."""

from __future__ import annotations

from typing import Any

from fastapi import HTTPException, Request

MERGE_PATCH = "application/merge-patch+json"
ACCEPTED = {MERGE_PATCH, "application/json"}


def merge_patch_body(request: Request, patch: Any) -> None:
    """Refuse media types other than merge patch (or plain JSON) and non-object bodies."""
    media = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media not in ACCEPTED:
        raise HTTPException(415, f"send the patch as {MERGE_PATCH}, not {media or 'nothing'}")
    if not isinstance(patch, dict):
        raise HTTPException(422, "a merge patch of a document must be a JSON object")
