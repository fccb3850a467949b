"""Series points by the UTC day on PostgreSQL: partitions made ahead, and dropped when past.

``series_points`` is partitioned by range of time (its ``t_us``), one
partition a day, named ``series_points_pYYYYMMDD``, with a default partition
for any point outside them (a device whose clock is years off, a backfill
of long ago).  Housekeeping makes the next :data:`AHEAD_DAYS` days' partitions
before their values come (a partition cannot be made for a range the default
one already holds rows of), and drops the days wholly past retention: a day
goes at once, without deleting its rows one by one.  The points left in the
default partition are pruned by rows, as on SQLite (storage.series).

On SQLite there are no partitions: every function here does nothing.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from datetime import UTC, date, datetime, timedelta
from typing import Any, cast

from sqlalchemy import BigInteger, Column, MetaData, Table, inspect, select
from sqlalchemy.ext.compiler import compiles
from sqlalchemy.orm import Session
from sqlalchemy.schema import DDLElement
from sqlalchemy.sql.compiler import DDLCompiler

from storage import orm

AHEAD_DAYS = 7
"""Days of partitions made ahead of today."""
_POINTS = cast(Table, orm.SeriesPoint.__table__)
PREFIX = f"{_POINTS.name}_p"
DEFAULT = f"{_POINTS.name}_default"
_DAY_NAME = re.compile(rf"{re.escape(PREFIX)}(\d{{8}})")
_DAY_US = 86_400 * 1_000_000
_EPOCH = date(1970, 1, 1)
_DEFAULT_TABLE = Table(DEFAULT, MetaData(), Column("t_us", BigInteger))
"""The default partition, as read here: not the ORM's (its schema is the parent's)."""


def partition_name(day: date) -> str:
    return f"{PREFIX}{day:%Y%m%d}"


def _day_us(day: date) -> int:
    return (day - _EPOCH).days * _DAY_US


class _DayPartition(DDLElement):
    """``CREATE TABLE … PARTITION OF series_points FOR VALUES FROM (day) TO (next day)``."""

    def __init__(self, day: date) -> None:
        self.day = day


class _DropPartition(DDLElement):
    def __init__(self, name: str) -> None:
        self.name = name


@compiles(_DayPartition, "postgresql")
def _create(element: _DayPartition, compiler: DDLCompiler, **kw: Any) -> str:
    quote = compiler.preparer.quote
    start = _day_us(element.day)
    return (
        f"CREATE TABLE IF NOT EXISTS {quote(partition_name(element.day))} "
        f"PARTITION OF {compiler.preparer.format_table(_POINTS)} "
        f"FOR VALUES FROM ({start}) TO ({start + _DAY_US})"
    )


@compiles(_DropPartition, "postgresql")
def _drop(element: _DropPartition, compiler: DDLCompiler, **kw: Any) -> str:
    return f"DROP TABLE IF EXISTS {compiler.preparer.quote(element.name)}"


def days(session: Session) -> list[date]:
    """The days that have a partition of their own, in order."""
    names = inspect(session.connection()).get_table_names()
    return sorted(
        datetime.strptime(found[1], "%Y%m%d").replace(tzinfo=UTC).date()
        for name in names
        if (found := _DAY_NAME.fullmatch(name))
    )


def _ensure_postgresql(session: Session, today: date) -> int:
    held = set(days(session))
    made = 0
    for k in range(AHEAD_DAYS + 1):
        day = today + timedelta(days=k)
        if day not in held and not _default_holds(session, day):
            session.execute(_DayPartition(day))
            made += 1
    return made


def _default_holds(session: Session, day: date) -> bool:
    """Whether the default partition holds points of ``day`` (then the day keeps them there:
    a partition of its own cannot be made)."""
    start = _day_us(day)
    t_us = _DEFAULT_TABLE.c.t_us
    found = session.execute(
        select(t_us).where(t_us >= start, t_us < start + _DAY_US).limit(1)
    ).first()
    return found is not None


def _drop_postgresql(session: Session, before: date) -> int:
    gone = [day for day in days(session) if day < before]
    for day in gone:
        session.execute(_DropPartition(partition_name(day)))
    return len(gone)


def _nothing(session: Session, day: date) -> int:
    return 0


_ENSURE: dict[str, Callable[[Session, date], int]] = {
    "postgresql": _ensure_postgresql,
    "sqlite": _nothing,
}
_DROP: dict[str, Callable[[Session, date], int]] = {
    "postgresql": _drop_postgresql,
    "sqlite": _nothing,
}


def ensure(session: Session, today: date) -> int:
    """Make the partitions of ``today`` and the :data:`AHEAD_DAYS` after it that are missing
    (PostgreSQL); how many were made."""
    return _ENSURE[session.get_bind().dialect.name](session, today)


def drop_before(session: Session, day: date) -> int:
    """Drop the partitions of the days before ``day``, their points with them; how many."""
    return _DROP[session.get_bind().dialect.name](session, day)


def is_partition(name: str) -> bool:
    """Whether ``name`` is a partition of the points (made here, not by the ORM's schema)."""
    return name == DEFAULT or _DAY_NAME.fullmatch(name) is not None
