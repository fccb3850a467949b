"""The media types a merge-patch route accepts."""

from __future__ import annotations

from fastapi import Depends, HTTPException, Request

MERGE_PATCH = "application/merge-patch+json"
ACCEPTED = frozenset({MERGE_PATCH, "application/json"})


def require_merge_patch(request: Request) -> None:
    """Refuse a body that is neither a merge patch nor plain JSON (before parsing it)."""
    media = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media not in ACCEPTED:
        raise HTTPException(415, f"send the patch as {MERGE_PATCH}, not {media or 'nothing'}")


MERGE_PATCH_ONLY = [Depends(require_merge_patch)]
