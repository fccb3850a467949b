"""Rollups: each series aggregated over aligned windows of 1 min and 1 h.

A day of a variable reporting every second, in 1-minute buckets, would read
86,400 points; from the 1-minute rollup it reads 1,440 rows, and a week in
1-hour buckets reads 168 rows of the 1-hour one.

A mark (:class:`storage.orm.RollupMark`) says how far the windows hold every
point.  Points after it, as live values are, go into the raw points alone:
every so often :func:`catch_up` adds those that came since, a stretch of time
in one statement a width, and moves the mark (a series reporting every second
gets one upsert of its 1 min window per stretch, not sixty).  A point at or
before the mark, sent late or again, is added as it is written (:func:`add`):
counts and sums add up, the least and greatest are kept, the first and last by
time.  A point sent again at a time its series holds replaces the old one,
which no sum can take back, so the windows holding such points are computed
again from the raw points.  Readers take the windows before the mark's and the
raw points after (storage.series), so an answer never depends on how far the
mark has come.

On PostgreSQL a writer reads the mark under a shared advisory lock that
:func:`catch_up` takes alone ("LOMR"): the mark cannot pass a point that a
transaction still open has written after it.  SQLite has one writer at a time.

:func:`covering` says which rollup answers a bucket query exactly: one whose
width divides the buckets' and the range's ends.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

from sqlalchemy import (
    BigInteger,
    ColumnElement,
    Insert,
    Select,
    Table,
    and_,
    bindparam,
    case,
    delete,
    func,
    or_,
    select,
    true,
    tuple_,
    update,
)
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from storage import orm
from storage.compiled import DIALECTS, Bulk, Compiled, each, keys_param, unnested_rows

WIDTHS_US: tuple[int, ...] = (60_000_000, 3_600_000_000)
"""The rollups kept: 1 min and 1 h windows, aligned to the epoch.  (1 s windows would
hold as many rows as a variable reporting every second has points.)"""

_ROLLUPS = cast(Table, orm.SeriesRollup.__table__)
_POINTS = cast(Table, orm.SeriesPoint.__table__)
_SERIES = cast(Table, orm.Series.__table__)
_MARK = cast(Table, orm.RollupMark.__table__)
_KEY = ("series", "width_us", "t_us")


@dataclass(slots=True)
class Window:
    """A window's aggregates as they are summed up."""

    n: int = 0
    n_num: int = 0
    total: float = 0.0
    low: float | None = None
    high: float | None = None
    first_t: int | None = None
    first: float | None = None
    last_t: int | None = None
    last: float | None = None

    def add(self, t_us: int, num: float | None) -> None:
        self.n += 1
        if num is None:
            return
        self.n_num += 1
        self.total += num
        self.low = num if self.low is None else min(self.low, num)
        self.high = num if self.high is None else max(self.high, num)
        if self.first_t is None or t_us < self.first_t:
            self.first_t, self.first = t_us, num
        if self.last_t is None or t_us >= self.last_t:
            self.last_t, self.last = t_us, num

    def row(self, series: int, width_us: int, t_us: int) -> dict[str, Any]:
        return {
            "series": series,
            "width_us": width_us,
            "t_us": t_us,
            "n": self.n,
            "n_num": self.n_num,
            "total": self.total if self.n_num else None,
            "low": self.low,
            "high": self.high,
            "first_t": self.first_t,
            "first": self.first,
            "last_t": self.last_t,
            "last": self.last,
        }


def _merging(insert: Any, least: Callable[..., Any], greatest: Callable[..., Any]) -> Insert:
    """The upsert that adds a batch's windows to those stored (the dialect's own insert)."""
    statement = insert(_ROLLUPS)
    new, old = statement.excluded, _ROLLUPS.c
    earlier = or_(old.first_t.is_(None), and_(new.first_t.is_not(None), new.first_t < old.first_t))
    later = or_(old.last_t.is_(None), and_(new.last_t.is_not(None), new.last_t >= old.last_t))
    merged: dict[str, ColumnElement[Any]] = {
        "n": old.n + new.n,
        "n_num": old.n_num + new.n_num,
        "total": case(
            (old.total.is_(None), new.total),
            (new.total.is_(None), old.total),
            else_=old.total + new.total,
        ),
        "low": least(func.coalesce(old.low, new.low), func.coalesce(new.low, old.low)),
        "high": greatest(func.coalesce(old.high, new.high), func.coalesce(new.high, old.high)),
        "first_t": case((earlier, new.first_t), else_=old.first_t),
        "first": case((earlier, new.first), else_=old.first),
        "last_t": case((later, new.last_t), else_=old.last_t),
        "last": case((later, new.last), else_=old.last),
    }
    return cast(Insert, statement.on_conflict_do_update(index_elements=list(_KEY), set_=merged))


def _replacing(insert: Any) -> Insert:
    """The upsert that puts windows computed again in place of those stored."""
    statement = insert(_ROLLUPS)
    columns = [c.name for c in _ROLLUPS.c if c.name not in _KEY]
    return cast(
        Insert,
        statement.on_conflict_do_update(
            index_elements=list(_KEY), set_={c: statement.excluded[c] for c in columns}
        ),
    )


_COLUMNS = tuple(c.name for c in _ROLLUPS.c)


def _merging_postgresql(table: Table) -> Any:
    """PostgreSQL's insert, its rows passed as arrays (storage.compiled.Bulk)."""
    return postgresql.insert(table).from_select(_COLUMNS, unnested_rows(table, _COLUMNS))


_MERGE = Bulk(
    _merging(sqlite.insert, func.min, func.max),  # SQLite's min(a, b) is scalar
    _merging(_merging_postgresql, func.least, func.greatest),
    _COLUMNS,
)
_REPLACE = Compiled(
    {"postgresql": _replacing(postgresql.insert), "sqlite": _replacing(sqlite.insert)}
)


def _stored(dialect: str) -> Select[Any]:
    return select(_POINTS.c.series, _POINTS.c.t_us).where(
        tuple_(_POINTS.c.series, _POINTS.c.t_us).in_(each("keys", dialect, int, int))
    )


_STORED = Compiled({dialect: _stored(dialect) for dialect in DIALECTS})


def stored_keys(session: Session, keys: Sequence[tuple[int, int]]) -> set[tuple[int, int]]:
    """Which ``(series, t_us)`` of ``keys`` hold a point already."""
    if not keys:
        return set()
    return {(s, t) for s, t in _STORED.fetch(session, {"keys": keys_param(keys)})}


LOCK_KEY = 0x4C4F4D52
"""The advisory lock around the mark ("LOMR"): shared by writers, :func:`catch_up`'s alone."""


def _lock(session: Session, *, shared: bool) -> None:
    if session.get_bind().dialect.name == "postgresql":
        lock = func.pg_advisory_xact_lock_shared if shared else func.pg_advisory_xact_lock
        session.execute(select(lock(LOCK_KEY, func.hashtext(func.current_schema()))))


def mark(session: Session) -> int:
    """How far the windows hold every point (µs), for a writer of points: one written at or
    before it is added to its windows by that writer (:func:`add`), one after it by
    :func:`catch_up`.  On PostgreSQL the mark stays put until the transaction ends."""
    _lock(session, shared=True)
    return int(session.execute(_READ_MARK).scalar_one())


def read_mark(session: Session) -> int:
    """The mark, for a reader: the windows before the one holding it hold all their points."""
    return int(session.execute(_READ_MARK).scalar_one())


def _next_point(dialect: str) -> Select[Any]:
    """The earliest time after ``after`` that any series holds a point at."""
    p, after = _POINTS.c, bindparam("after", type_=BigInteger)
    if dialect == "postgresql":  # the days' partitions after it, by the BRIN on time
        return select(func.min(p.t_us)).where(p.t_us > after)
    # SQLite: one seek of the key a series (its time alone is in no index)
    earliest = (
        select(func.min(p.t_us)).where(p.series == _SERIES.c.pk, p.t_us > after).scalar_subquery()
    )
    return select(func.min(earliest)).select_from(_SERIES)


def aggregates(t_us: Any, num: Any) -> list[Any]:
    """A group of points' aggregates, as a window holds them (``first_t`` and ``last_t``:
    the times of the earliest and latest with a number; their numbers are joined after)."""
    numbered = case((num.is_not(None), t_us))
    return [
        func.count().label("n"),
        func.count(num).label("n_num"),
        func.sum(num).label("total"),
        func.min(num).label("low"),
        func.max(num).label("high"),
        func.min(numbered).label("first_t"),
        func.max(numbered).label("last_t"),
    ]


def _catching_up(dialect: str) -> Insert:
    """The upsert that adds the points in ``(after, through]`` to their ``width`` windows."""
    p = _POINTS.c
    width = bindparam("width", type_=BigInteger)
    after, through = bindparam("after", type_=BigInteger), bindparam("through", type_=BigInteger)
    # each series' range of the key (SQLite: as a join it would read the whole table, no
    # index holding time alone)
    inside = (
        select(p.series, (p.t_us - p.t_us % width).label("w"), p.t_us, p.num)
        .where(p.series.in_(select(_SERIES.c.pk)), p.t_us > after, p.t_us <= through)
        .subquery()
    )
    c = inside.c
    grouped = select(c.series, c.w, *aggregates(c.t_us, c.num)).group_by(c.series, c.w).subquery()
    g = grouped.c
    first, last = _POINTS.alias("first_point"), _POINTS.alias("last_point")
    windows = (
        select(
            g.series,
            width,
            g.w,
            g.n,
            g.n_num,
            g.total,
            g.low,
            g.high,
            g.first_t,
            first.c.num,
            g.last_t,
            last.c.num,
        )
        .select_from(grouped)
        .outerjoin(first, and_(first.c.series == g.series, first.c.t_us == g.first_t))
        .outerjoin(last, and_(last.c.series == g.series, last.c.t_us == g.last_t))
        .where(true())  # SQLite: an upsert's select needs a WHERE, or ON CONFLICT is misread
    )
    upsert = (
        _merging(
            lambda table: postgresql.insert(table).from_select(_COLUMNS, windows),
            func.least,
            func.greatest,
        )
        if dialect == "postgresql"
        else _merging(
            lambda table: sqlite.insert(table).from_select(_COLUMNS, windows), func.min, func.max
        )
    )
    return upsert.returning(_ROLLUPS.c.t_us)  # a row a window written


_READ_MARK = select(_MARK.c.t_us)
_NEXT = {dialect: _next_point(dialect) for dialect in DIALECTS}
_CATCH_UP = {dialect: _catching_up(dialect) for dialect in DIALECTS}


def catch_up(session: Session, through_us: int, span_us: int) -> tuple[int, bool]:
    """Add the points after the mark to their windows, up to ``through_us`` and at most
    ``span_us`` past the first of them, and move the mark there: how many windows were
    written, and whether the mark reached ``through_us``.  Alone on PostgreSQL: it waits
    for the writers of points to commit, and they for it."""
    _lock(session, shared=False)
    done = int(session.execute(_READ_MARK).scalar_one())
    if through_us <= done:
        return 0, True
    dialect = session.get_bind().dialect.name
    first = session.execute(_NEXT[dialect], {"after": done}).scalar()
    end = through_us if first is None else min(through_us, max(done, int(first) - 1) + span_us)
    written = 0
    if first is not None and first <= end:
        for width in WIDTHS_US:
            result = session.execute(
                _CATCH_UP[dialect], {"width": width, "after": done, "through": end}
            )
            written += len(result.all())
    session.execute(update(_MARK).values(t_us=end))
    return written, end == through_us


def add(
    session: Session, points: Iterable[Mapping[str, Any]], replaced: set[tuple[int, int]]
) -> None:
    """Add ``points`` (``series``, ``t_us``, ``num``), just written, to their windows;
    those holding a point in ``replaced`` (one that took the place of another) are
    computed again from the raw points."""
    windows: dict[tuple[int, int, int], Window] = {}
    for point in points:
        series, t_us = point["series"], point["t_us"]
        for width in WIDTHS_US:
            key = (series, width, t_us - t_us % width)
            windows.setdefault(key, Window()).add(t_us, point["num"])
    again = {(s, w, t - t % w) for s, t in replaced for w in WIDTHS_US}
    _MERGE.run(session, [w.row(*key) for key, w in windows.items() if key not in again])
    _REPLACE.run(session, [_computed(session, *key).row(*key) for key in again])


def _computed(session: Session, series: int, width_us: int, t_us: int) -> Window:
    window = Window()
    for t, num in session.execute(
        select(_POINTS.c.t_us, _POINTS.c.num)
        .where(
            _POINTS.c.series == series,
            _POINTS.c.t_us >= t_us,
            _POINTS.c.t_us < t_us + width_us,
        )
        .order_by(_POINTS.c.t_us)
    ):
        window.add(t, num)
    return window


def covering(from_us: int, to_us: int, every_us: int) -> int | None:
    """The widest rollup that answers buckets of ``every_us`` over ``[from_us, to_us)``
    exactly (its width divides all three), or None: read the raw points."""
    for width in sorted(WIDTHS_US, reverse=True):
        if every_us % width == 0 and from_us % width == 0 and to_us % width == 0:
            return width
    return None


def prune(session: Session, series: int, width_us: int, before_us: int, limit: int) -> int:
    """Delete up to ``limit`` windows of ``series`` and ``width_us`` that end by
    ``before_us``, the earliest first (one range of the key); how many went."""
    doomed = (
        select(_ROLLUPS.c.t_us)
        .where(
            _ROLLUPS.c.series == series,
            _ROLLUPS.c.width_us == width_us,
            _ROLLUPS.c.t_us <= before_us - width_us,
        )
        .order_by(_ROLLUPS.c.t_us)
        .limit(limit)
    )
    starts = session.scalars(doomed).all()
    if not starts:
        return 0
    session.execute(
        delete(_ROLLUPS).where(
            _ROLLUPS.c.series == series,
            _ROLLUPS.c.width_us == width_us,
            _ROLLUPS.c.t_us <= starts[-1],
        )
    )
    return len(starts)
