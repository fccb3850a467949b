"""Pages of a list: every list the API serves comes as ``{"items": [...], "next_cursor"}``.

A cursor is opaque to the client: the key of the last item of the page, base64url
encoded.  The client passes it back as ``?cursor=`` (the ``Link: rel="next"``
header carries the whole next URL); a page with no ``next_cursor`` is the last.
"""

from __future__ import annotations

import base64
from typing import Annotated

from pydantic import Field

from lom.errors import Invalid
from lom.types import Model

CURSOR_FIELD = "cursor"


class Page(Model):
    """What every page holds besides its ``items``."""

    next_cursor: Annotated[
        str | None,
        Field(description="Pass back as cursor= for the next page (also in the Link header)"),
    ] = None


def encode_cursor(key: str) -> str:
    """The cursor that continues after the item whose key is ``key``."""
    return base64.urlsafe_b64encode(key.encode()).decode().rstrip("=")


def decode_cursor(cursor: str) -> str:
    """The key ``cursor`` continues after; :class:`Invalid` naming ``cursor`` if it is not one."""
    try:
        padded = cursor + "=" * (-len(cursor) % 4)
        key = base64.b64decode(padded, altchars=b"-_", validate=True).decode()
    except ValueError as exc:  # binascii.Error and UnicodeDecodeError are ValueErrors
        raise not_a_cursor() from exc
    if "\x00" in key:
        raise not_a_cursor()
    return key


def decode_int_cursor(cursor: str) -> int:
    """A cursor whose key is a whole number (a revision, a row)."""
    key = decode_cursor(cursor)
    if not key.isascii() or not key.isdigit() or len(key) > 18:  # below 2**63
        raise not_a_cursor()
    return int(key)


def not_a_cursor() -> Invalid:
    """The refusal of a cursor this server did not issue (or cannot follow any more)."""
    return Invalid("not a cursor this server issued", loc=(CURSOR_FIELD,), part="query")
