"""Reading time series: a variable's raw points over a time range, or aligned buckets of them.

Points are keyed by (series, time), so each read is one index range.  Times
are UTC microseconds; a range is ``[from, to)``.  Buckets are aligned to
``from``: bucket k holds ``[from + k*every, from + (k+1)*every)``; every
bucket of the range is answered, the empty ones with a count of 0.  The
aggregates are computed by the database over ``num``, the value as a number
(storage.values.number_of: a structure's first numeric field), ``first``
and ``last`` included (the earliest and latest points with a number); the
raw points hold the values as they came.  An aligned query reads the
rollups (storage.rollups) instead of the points, with the same answer: their
windows up to the rollups' mark, and the points after it (the bucket across
the mark from both).
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from enum import Enum
from itertools import accumulate, repeat
from typing import Any

from sqlalchemy import (
    BigInteger,
    ColumnElement,
    Select,
    and_,
    bindparam,
    delete,
    func,
    null,
    select,
)
from sqlalchemy.orm import Session, aliased
from sqlalchemy.sql import ClauseElement

from lom import snvt
from lom.errors import NotFound
from storage import orm, rollups
from storage.compiled import Compiled
from storage.values import from_micros


class Agg(Enum):
    mean = "mean"
    min = "min"
    max = "max"
    first = "first"
    last = "last"
    count = "count"


@dataclass(frozen=True, slots=True)
class Point:
    t_us: int
    value: Any
    source: str


@dataclass(frozen=True, slots=True)
class Buckets:
    """``count`` aligned buckets, ``every_us`` wide from ``from_us``, as columns: each
    aggregate's values in turn (None where a bucket holds no number; a count of 0 where
    it holds no point)."""

    from_us: int
    every_us: int
    count: int
    columns: dict[Agg, list[Any]]

    def __len__(self) -> int:
        return self.count

    @property
    def t_us(self) -> list[int]:
        """Where each starts (µs)."""
        return list(range(self.from_us, self.from_us + self.count * self.every_us, self.every_us))

    def times(self) -> list[datetime]:
        """Where each starts, as a time (UTC)."""
        if not self.count:
            return []
        step, first = timedelta(microseconds=self.every_us), from_micros(self.from_us)
        return list(accumulate(repeat(step, self.count - 1), operator.add, initial=first))


@dataclass(frozen=True, slots=True)
class Found:
    """A variable's series (None: nothing was ever stored) and its type."""

    series: int | None
    type: str | None
    """None for a series whose variable is no longer in its node's model."""


def series_of(session: Session, node_id: str, name: str) -> Found:
    """The series of variable ``name`` of ``node_id``.

    Raises NotFound for a node, or a variable, that does not exist."""
    nv = orm.NetworkVariable
    found = session.execute(
        select(orm.Node.pk, nv.type, orm.Series.pk)
        .outerjoin(nv, (nv.node_pk == orm.Node.pk) & (nv.name == name))
        .outerjoin(orm.Series, (orm.Series.node_pk == orm.Node.pk) & (orm.Series.name == name))
        .where(orm.Node.id == node_id)
    ).first()
    if found is None:
        raise NotFound(f"no node {node_id!r}", loc=("node_id",), part="path")
    _, kind, series = found
    if kind is None and series is None:
        raise NotFound(
            f"node {node_id!r} has no network variable {name!r}", loc=("name",), part="path"
        )
    return Found(series, kind)


def points(session: Session, found: Found, from_us: int, to_us: int, limit: int) -> list[Point]:
    """The first ``limit`` points of ``found`` in ``[from_us, to_us)``, in time order, each
    value in its type's form."""
    if found.series is None:
        return []
    p = orm.SeriesPoint
    rows = session.execute(
        select(p.t_us, p.value, p.source)
        .where(p.series == found.series, p.t_us >= from_us, p.t_us < to_us)
        .order_by(p.t_us)
        .limit(limit)
    )
    kind = found.type or ""
    return [Point(t, snvt.as_stored(kind, value), source) for t, value, source in rows]


def buckets(
    session: Session,
    series: int | None,
    from_us: int,
    to_us: int,
    every_us: int,
    aggs: Sequence[Agg],
) -> Buckets:
    """Every bucket of ``[from_us, to_us)``, ``every_us`` wide, with ``aggs`` of each: from
    the widest rollup that answers exactly (storage.rollups.covering), else the points."""
    found: Sequence[Sequence[Any]] = []
    if series is not None:
        width = rollups.covering(from_us, to_us, every_us)
        ends = Agg.first in aggs or Agg.last in aggs  # the joins that find them cost most
        split = from_us if width is None else _complete(rollups.read_mark(session), width)
        split = min(max(split, from_us), to_us)
        if width is not None and split > from_us:  # the windows that hold all their points
            found = (
                _WINDOWS.fetch(  # a bucket is a window: its row as it is stored
                    session, {"series": series, "width": width, "from_us": from_us, "to_us": split}
                )
                if width == every_us
                else session.execute(
                    _from_rollups(series, width, from_us, split, every_us, ends)
                ).all()
            )
        if split < to_us:  # the rest from the points, the bucket across the split joined
            found = _joined(
                found,
                session.execute(_from_points(series, from_us, split, to_us, every_us, ends)).all(),
                (split - from_us) // every_us,
            )
    count = len(range(from_us, to_us, every_us))
    held = [int(row[0]) for row in found]
    columns: dict[Agg, list[Any]] = {}
    for agg in aggs:
        column = columns[agg] = [_EMPTY[agg]] * count
        for k, value in zip(held, _READ[agg](found), strict=True):
            column[k] = value
    return Buckets(from_us, every_us, count, columns)


_COLUMNS = ("k", "n", "n_num", "total", "low", "high", "first", "last")
"""The columns of each grouped row, in this order (the readers of :data:`_READ` index it)."""


def _complete(mark_us: int, width_us: int) -> int:
    """Where the windows of ``width_us`` that hold every point end: those that start before
    it end at or before the rollups' mark (storage.rollups)."""
    after = mark_us + 1
    return after - after % width_us


def _joined(before: _Rows, after: _Rows, k: int) -> _Rows:
    """Rows of buckets before a time and after it, the bucket ``k`` across it (in both, its
    earlier part in ``before``) made one."""
    early = next((row for row in before if row[0] == k), None)
    late = next((row for row in after if row[0] == k), None)
    if early is None or late is None:
        return [*before, *after]
    _, n, n_num, total, low, high, first, last = early
    _, n2, n_num2, total2, low2, high2, first2, last2 = late
    merged = (
        k,
        int(n) + int(n2),
        int(n_num) + int(n_num2),
        _either(total, total2, lambda a, b: float(a) + float(b)),
        _either(low, low2, min),
        _either(high, high2, max),
        first if first is not None else first2,
        last2 if last2 is not None else last,
    )
    return [*(row for row in before if row[0] != k), merged, *(row for row in after if row[0] != k)]


def _either(a: Any, b: Any, both: Callable[[Any, Any], Any]) -> Any:
    return b if a is None else a if b is None else both(a, b)


def _from_points(
    series: int, from_us: int, since_us: int, to_us: int, every_us: int, ends: bool
) -> Select[Any]:
    """Buckets aligned to ``from_us`` of the points in ``[since_us, to_us)``."""
    p = orm.SeriesPoint
    k: ColumnElement[int] = ((p.t_us - from_us) // every_us).label("k")
    grouped = (
        select(k, *rollups.aggregates(p.t_us, p.num))
        .where(p.series == series, p.t_us >= since_us, p.t_us < to_us)
        .group_by(k)
        .subquery()
    )
    c = grouped.c
    head = (c.k, c.n, c.n_num, c.total, c.low, c.high)
    if not ends:
        return select(*head, null().label("first"), null().label("last"))
    first, last = aliased(orm.SeriesPoint), aliased(orm.SeriesPoint)
    return (
        select(*head, first.num.label("first"), last.num.label("last"))
        .outerjoin(first, (first.series == series) & (first.t_us == c.first_t))
        .outerjoin(last, (last.series == series) & (last.t_us == c.last_t))
    )


def _windows() -> ClauseElement:
    r = orm.SeriesRollup
    start, width = bindparam("from_us", type_=BigInteger), bindparam("width", type_=BigInteger)
    k: ColumnElement[int] = (r.t_us - start) // width
    return select(k, r.n, r.n_num, r.total, r.low, r.high, r.first, r.last).where(
        r.series == bindparam("series"),
        r.width_us == width,
        r.t_us >= start,
        r.t_us < bindparam("to_us", type_=BigInteger),
    )


_WINDOWS = Compiled(_windows())
"""A rollup's windows over a range, one a bucket: nothing to group or join (read as the
driver gives the rows: the numbers as they are)."""


def _from_rollups(
    series: int, width_us: int, from_us: int, to_us: int, every_us: int, ends: bool
) -> Select[Any]:
    r = orm.SeriesRollup
    k: ColumnElement[int] = ((r.t_us - from_us) // every_us).label("k")
    grouped = (
        select(
            k,
            func.sum(r.n).label("n"),
            func.sum(r.n_num).label("n_num"),
            func.sum(r.total).label("total"),
            func.min(r.low).label("low"),
            func.max(r.high).label("high"),
            func.min(r.first_t).label("first_t"),
            func.max(r.last_t).label("last_t"),
        )
        .where(r.series == series, r.width_us == width_us, r.t_us >= from_us, r.t_us < to_us)
        .group_by(k)
        .subquery()
    )
    c = grouped.c
    head = (c.k, c.n, c.n_num, c.total, c.low, c.high)
    if not ends:
        return select(*head, null().label("first"), null().label("last"))
    first, last = aliased(orm.SeriesRollup), aliased(orm.SeriesRollup)

    def holding(window: Any, t: Any, column: Any) -> ColumnElement[bool]:
        """The window of the rollup that holds time ``t``, and ``t`` its first or last."""
        return and_(
            window.series == series,
            window.width_us == width_us,
            window.t_us == t - t % width_us,
            column == t,
        )

    return (
        select(*head, first.first.label("first"), last.last.label("last"))
        .outerjoin(first, holding(first, c.first_t, first.first_t))
        .outerjoin(last, holding(last, c.last_t, last.last_t))
    )


_N, _N_NUM, _TOTAL, _LOW, _HIGH, _FIRST, _LAST = range(1, len(_COLUMNS))
_Rows = Sequence[Sequence[Any]]


def _numbers(column: int) -> Callable[[_Rows], list[float | None]]:
    def read(rows: _Rows) -> list[float | None]:
        return [None if row[column] is None else float(row[column]) for row in rows]

    return read


def _means(rows: _Rows) -> list[float | None]:
    return [float(row[_TOTAL]) / int(row[_N_NUM]) if row[_N_NUM] else None for row in rows]


_READ: dict[Agg, Callable[[_Rows], list[Any]]] = {
    Agg.count: lambda rows: [int(row[_N]) for row in rows],
    Agg.mean: _means,
    Agg.min: _numbers(_LOW),
    Agg.max: _numbers(_HIGH),
    Agg.first: _numbers(_FIRST),
    Agg.last: _numbers(_LAST),
}
"""Each aggregate of the buckets that hold a point, from their rows (columns as
:data:`_COLUMNS` names them; a sum may come as a Decimal)."""
_EMPTY: dict[Agg, Any] = {agg: 0 if agg is Agg.count else None for agg in Agg}
"""Each aggregate of a bucket that holds no point."""


# -- retention ----------------------------------------------------------------------------


def all_series(session: Session, after: int, limit: int) -> list[int]:
    """Up to ``limit`` series numbers past ``after``, in order: retention walks them all."""
    return list(
        session.scalars(
            select(orm.Series.pk).where(orm.Series.pk > after).order_by(orm.Series.pk).limit(limit)
        )
    )


def prune_points(session: Session, series: int, before_us: int, limit: int) -> int:
    """Delete up to ``limit`` points of ``series`` before ``before_us``, the earliest first
    (one range of the key); how many went."""
    p = orm.SeriesPoint
    times = session.scalars(
        select(p.t_us).where(p.series == series, p.t_us < before_us).order_by(p.t_us).limit(limit)
    ).all()
    if times:
        session.execute(delete(p).where(p.series == series, p.t_us <= times[-1]))
    return len(times)
