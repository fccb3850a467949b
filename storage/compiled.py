"""Statements compiled once for the database's own driver, for the writes that run by the
thousand rows.

A Core statement run through a session processes every parameter of every
row (bind processors, type coercion): for a batch of values that was more
than half its cost.  These statements are still built from the ORM's tables
(never pasted as SQL): each is compiled once per dialect, its parameters
named, and run with rows its caller has already put in the driver's form
(:func:`json_param`, :func:`time_param`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from typing import Any

import orjson
from sqlalchemy.dialects import sqlite
from sqlalchemy.dialects.postgresql import psycopg
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import Session
from sqlalchemy.sql import ClauseElement
from sqlalchemy.sql.compiler import SQLCompiler

DIALECTS: dict[str, Dialect] = {
    "sqlite": sqlite.dialect(paramstyle="named"),  # :name, from a dict
    "postgresql": psycopg.dialect(),  # type: ignore[no-untyped-call]  # %(name)s, a dict
}


def driver_sql(statement: ClauseElement, dialect: str) -> str:
    """``statement`` compiled for ``dialect``'s driver, its parameters named.

    Every parameter must be named (a ``bindparam`` or a column's own): a constant
    written as a plain value would become one nobody passes (write it as
    ``literal_column``)."""
    compiled = statement.compile(dialect=DIALECTS[dialect])
    assert isinstance(compiled, SQLCompiler)
    unnamed = [name for name, bind in compiled.binds.items() if bind.unique]
    assert not unnamed, f"constants compiled as parameters: {unnamed}"
    return str(compiled)


class Compiled:
    """One statement (or one a dialect, an upsert, say), compiled for each dialect once, run
    over many rows at a time."""

    def __init__(self, statement: ClauseElement | Mapping[str, ClauseElement]) -> None:
        def of(name: str) -> ClauseElement:
            return statement[name] if isinstance(statement, Mapping) else statement

        self.sql = {name: driver_sql(of(name), name) for name in DIALECTS}

    def run(self, session: Session, rows: Sequence[dict[str, Any]]) -> None:
        if rows:
            connection = session.connection()
            connection.exec_driver_sql(self.sql[connection.dialect.name], list(rows))


def json_param(value: Any) -> str:
    """A JSON column's parameter as the drivers take it: the text (PostgreSQL casts it)."""
    return orjson.dumps(value).decode()


def _sqlite_time(value: datetime) -> str:
    """The text SQLAlchemy writes for ``value`` in a UTC column of SQLite."""
    return value.astimezone(UTC).replace(tzinfo=None).isoformat(sep=" ", timespec="microseconds")


def _postgres_time(value: datetime) -> datetime:
    return value


TIME_PARAM = {"sqlite": _sqlite_time, "postgresql": _postgres_time}
"""A UTC time column's parameter, by dialect: SQLite's text, PostgreSQL's timestamptz."""


def time_param(dialect: str, value: datetime) -> Any:
    return TIME_PARAM[dialect](value)
