"""Dependencies, as named aliases; tests swap them with ``app.dependency_overrides``."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Header, Request
from sqlalchemy.orm import Session

from storage.config import Settings, get_settings
from storage.db import Database

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


def get_database(request: Request) -> Database:
    database: Database = request.app.state.database
    return database


DatabaseDep = Annotated[Database, Depends(get_database)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


def get_session(request: Request, database: DatabaseDep) -> Iterator[Session]:
    """The request's session, in the transaction the request owns.

    Scoped to the route function, so the transaction commits before the
    response is sent and a failed commit is never reported as success.
    """
    transaction = database.read if request.method in SAFE_METHODS else database.write
    with transaction() as session:
        yield session


SessionDep = Annotated[Session, Depends(get_session, scope="function")]


def parse_etags(value: str | None) -> frozenset[str] | None:
    """Entity tags of an If-Match / If-None-Match header; ``*`` stays ``*``."""
    if value is None:
        return None
    tags = set()
    for part in value.split(","):
        part = part.strip()
        if part == "*":
            tags.add("*")
        elif part.startswith('"') and part.endswith('"') and len(part) >= 2:
            tags.add(part[1:-1])
        elif part.startswith('W/"'):
            continue  # weak tags never match a strong comparison (RFC 9110 13.1.1)
        elif part:
            tags.add(part)
    return frozenset(tags)


def if_match(
    value: Annotated[str | None, Header(alias="If-Match")] = None,
) -> frozenset[str] | None:
    return parse_etags(value)


def if_none_match(
    value: Annotated[str | None, Header(alias="If-None-Match")] = None,
) -> frozenset[str] | None:
    return parse_etags(value)


IfMatchDep = Annotated[frozenset[str] | None, Depends(if_match)]
IfNoneMatchDep = Annotated[frozenset[str] | None, Depends(if_none_match)]
