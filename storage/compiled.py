"""Statements compiled once for the database's own driver, for the writes that run by the
thousand rows and the reads that look up a batch's keys.

A Core statement run through a session processes every parameter of every
row (bind processors, type coercion): for a batch of values that was more
than half its cost.  These statements are still built from the ORM's tables
(never pasted as SQL): each is compiled once per dialect, its parameters
named, and run with rows its caller has already put in the driver's form
(:func:`json_param`, :func:`time_param`).

A read of many keys takes them as one parameter, a JSON array the database
unpacks (:func:`each`), not as an ``IN`` list expanded into a parameter per
key for every call.  A :class:`Bulk` write on PostgreSQL takes its rows as
one JSON document the server unpacks (:func:`unnested`): one statement, one
round trip and one plan, where running a statement a row costs the server a
round of parse, bind and execute each.  (An array a column cost as much
again on the client: psycopg quotes each element of a text array with a
regular expression, and inspects each element's type.)  SQLite runs in the
process: its prepared statement over the rows is already the cheapest.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from typing import Any

import orjson
from sqlalchemy import (
    JSON,
    BigInteger,
    Column,
    ColumnElement,
    Select,
    String,
    Table,
    Text,
    bindparam,
    cast,
    func,
    literal_column,
)
from sqlalchemy import column as column_
from sqlalchemy import select as select_
from sqlalchemy.dialects import sqlite
from sqlalchemy.dialects.postgresql import JSONB, psycopg
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import Session
from sqlalchemy.sql import ClauseElement
from sqlalchemy.sql.compiler import SQLCompiler
from sqlalchemy.sql.selectable import TableValuedAlias
from sqlalchemy.types import TypeEngine

DIALECTS: dict[str, Dialect] = {
    "sqlite": sqlite.dialect(paramstyle="named"),  # :name, from a dict
    "postgresql": psycopg.dialect(),  # type: ignore[no-untyped-call]  # %(name)s, a dict
}


def driver_sql(statement: ClauseElement, dialect: str) -> str:
    """``statement`` compiled for ``dialect``'s driver, its parameters named.

    Every parameter must be named (a ``bindparam`` or a column's own): a constant
    written as a plain value would become one nobody passes (write it as
    ``literal_column``)."""
    # as for many rows: an insert does not return the keys it made (nobody reads them)
    compiled = statement.compile(dialect=DIALECTS[dialect], for_executemany=True)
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

    def once(self, session: Session, params: dict[str, Any]) -> None:
        """Run it once (a statement that writes many rows from a few parameters)."""
        connection = session.connection()
        connection.exec_driver_sql(self.sql[connection.dialect.name], params)

    def fetch(self, session: Session, params: dict[str, Any]) -> Sequence[Any]:
        """The rows a query answers, as the driver gives them (no result processing:
        numbers and text come as themselves, a JSON column as its text on SQLite).  The
        session's pending changes are flushed first, as its own queries would."""
        session.flush()
        connection = session.connection()
        result = connection.exec_driver_sql(self.sql[connection.dialect.name], params)
        return result.all()


class Bulk(Compiled):
    """A write of many rows: on PostgreSQL one statement over the rows as one parameter
    (``postgresql`` built over :func:`unnested` of ``names``), on SQLite one statement
    run for each row."""

    def __init__(self, sqlite: ClauseElement, postgresql: ClauseElement, names: Sequence[str]):
        super().__init__({"sqlite": sqlite, "postgresql": postgresql})
        self.names = tuple(names)

    def run(self, session: Session, rows: Sequence[dict[str, Any]]) -> None:
        if not rows:
            return
        connection = session.connection()
        if connection.dialect.name != "postgresql":
            connection.exec_driver_sql(self.sql[connection.dialect.name], list(rows))
            return
        names = self.names
        carried = [{**{n: row[n] for n in names}, ORDINALITY: i} for i, row in enumerate(rows, 1)]
        connection.exec_driver_sql(self.sql["postgresql"], {ROWS: orjson.dumps(carried).decode()})


ORDINALITY = "ordinality"
"""The column of :func:`unnested` that numbers its rows from 1, in the order given."""
ROWS = "rows"
"""The parameter of :func:`unnested`: the rows, one JSON array of objects."""


def unnested(columns: Mapping[str, Column[Any]]) -> TableValuedAlias:
    """PostgreSQL: rows passed as one parameter (:data:`ROWS`), a JSON array of objects
    keyed as ``columns`` and typed as their columns, as ``r`` (numbered in
    :data:`ORDINALITY`).  A JSON column's value is its text (:func:`json_param`): read it
    through :func:`typed`."""

    def carried(column: Column[Any]) -> TypeEngine[Any]:
        return Text() if isinstance(column.type, JSON) else column.type

    rows = func.json_to_recordset(cast(bindparam(ROWS), JSON)).table_valued(
        *(column_(name, carried(c)) for name, c in columns.items()),
        column_(ORDINALITY, BigInteger()),
    )
    return rows.render_derived(name="r", with_types=True)


def typed(rows: TableValuedAlias, name: str, column: Column[Any]) -> ColumnElement[Any]:
    """Column ``name`` of :func:`unnested` ``rows``, as ``column`` types it."""
    return cast(rows.c[name], column.type) if isinstance(column.type, JSON) else rows.c[name]


def unnested_rows(table: Table, names: Sequence[str]) -> Select[Any]:
    """PostgreSQL: ``table``'s columns ``names`` of rows passed as arrays, in the order
    given (an ``INSERT ... SELECT``'s rows)."""
    columns = {name: table.c[name] for name in names}
    rows = unnested(columns)
    return select_(*(typed(rows, n, c) for n, c in columns.items())).order_by(rows.c[ORDINALITY])


KEY_TYPES = {int: BigInteger, str: String}
"""The Python types a key of :func:`each` may have, as the SQL types it is read back as."""


def each(name: str, dialect: str, *types: type) -> Select[Any]:
    """The rows of the JSON array passed as parameter ``name`` (:func:`keys_param`):
    one column for each of ``types`` (an element is then an array of that many values),
    for ``column.in_(each(...))`` or ``tuple_(a, b).in_(each(...))``."""
    if dialect == "sqlite":
        element = func.json_each(bindparam(name)).table_valued("value").c.value
        if len(types) == 1:
            return select_(element)
        return select_(
            *(func.json_extract(element, literal_column(f"'$[{i}]'")) for i in range(len(types)))
        )
    array = cast(bindparam(name), JSONB)
    if len(types) == 1:
        text = func.jsonb_array_elements_text(array).table_valued("value").c.value
        return select_(cast(text, KEY_TYPES[types[0]]))
    row = func.jsonb_array_elements(array).table_valued("value").c.value
    parts: list[ColumnElement[Any]] = [
        cast(row.op("->>")(literal_column(str(i))), KEY_TYPES[kind]) for i, kind in enumerate(types)
    ]
    return select_(*parts)


def keys_param(keys: Sequence[Any]) -> str:
    """Keys (values, or tuples of them) as the parameter :func:`each` unpacks."""
    return orjson.dumps(list(keys)).decode()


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
