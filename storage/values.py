"""Values: every network-variable value that comes in, from any source, on one path.

A value is not a model edit.  Whether it comes from a REST write of an input,
a gateway reporting a device's outputs, an MQTT message or a simulation's
frame, :func:`ingest` takes it the same way:

1. each item is checked: its node (within the caller's reach), its variable,
   whether the caller may set a variable of that direction, its value against
   the variable's standard type (which also quantises it), and its time;
2. an accepted value is delivered along the control model's connections,
   hop by hop, as the network would (a delivery that would leave a limited
   writer's reach, or that its target's type refuses, refuses the item);
3. everything accepted is written in the caller's transaction, with a few
   statements whatever the batch's size: the variables' current values, each
   value appended to its time series (and added to its rollups if it is
   older than their mark; a live value waits for their catch-up:
   storage.rollups), and each node's revision moved once.

No document is re-rendered and no history is written: a read of a node whose
cached document is behind lays the current values over it
(:mod:`storage.nodes.current`), and :func:`refresh` renders such documents
again, a few at a time, in the background.

A refused item is reported with its index; the others are applied.  The
caller owns the transaction: a failure of the database loses the whole batch,
never part of one.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Any, Literal, cast

from sqlalchemy import (
    Insert,
    Table,
    and_,
    bindparam,
    literal_column,
    or_,
    select,
    tuple_,
    update,
)
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session
from sqlalchemy.sql import ClauseElement

from lom import snvt
from lom.access import Principal
from lom.errors import Forbidden, Invalid, LomError, NotFound, ReadOnly
from storage import events, nodes, orm, rollups
from storage.compiled import (
    DIALECTS,
    Bulk,
    Compiled,
    each,
    json_param,
    keys_param,
    time_param,
    typed,
    unnested,
    unnested_rows,
)
from storage.events import WriteSource
from storage.nodes import rows
from storage.nodes.current import CURRENT_VALUES, overlay

Direction = Literal["in", "out"]
BOTH: frozenset[Direction] = frozenset({"in", "out"})

MAX_HOPS = 64
"""A connection chain longer than this is a wiring mistake, not a design."""
_EPOCH = datetime(1970, 1, 1, tzinfo=UTC)


@dataclass(frozen=True, slots=True)
class Value:
    """One value for one variable of one node; ``t`` None: the time it is accepted."""

    node: str
    nv: str
    value: Any
    t: datetime | None = None


@dataclass(frozen=True, slots=True)
class Applied:
    """An accepted value as stored (coerced), its time, and where it was delivered."""

    index: int
    node: str
    nv: str
    value: Any
    t: datetime
    delivered_to: tuple[tuple[str, str], ...]


@dataclass(slots=True)
class Outcome:
    applied: list[Applied] = field(default_factory=list)
    refused: list[tuple[int, LomError]] = field(default_factory=list)
    """``(index, error)``; the error's fields are under the index (``(3, "value")``)."""
    etags: dict[str, str] = field(default_factory=dict)
    """Each written node's new ETag, by id."""


@dataclass(frozen=True, slots=True)
class _Variable:
    node_pk: int
    node: str
    name: str
    direction: str
    type: str
    series: int | None
    """Its series, once it has one."""


@dataclass(slots=True)
class _Point:
    variable: _Variable
    value: Any
    t_us: int


def micros(t: datetime) -> int:
    """``t`` as integer microseconds since the epoch (UTC), exactly."""
    delta = t.astimezone(UTC) - _EPOCH
    return (delta.days * 86_400 + delta.seconds) * 1_000_000 + delta.microseconds


def from_micros(t_us: int) -> datetime:
    return _EPOCH + timedelta(microseconds=t_us)


def number_of(value: Any) -> float | None:
    """The value as the aggregates read it: a number as itself, a truth as 0 or 1, a
    structure as its first numeric field (a switch's level), anything else as None."""
    if isinstance(value, bool):
        return float(value)
    if isinstance(value, int | float):
        number = float(value)
        return number if math.isfinite(number) else None
    if isinstance(value, Mapping):
        for item in value.values():
            if isinstance(item, int | float) and not isinstance(item, bool):
                return float(item)
    return None


def ingest(
    session: Session,
    items: Sequence[Value],
    *,
    actor: Principal,
    may_set: frozenset[Direction],
    source: WriteSource,
    now: datetime,
    max_future: timedelta,
    deliver: bool = True,
    event_data: Mapping[str, Any] | None = None,
) -> Outcome:
    """Check ``items``, deliver each along its connections, and write those accepted.

    ``actor`` must reach each item's node, and may set variables of the directions in
    ``may_set`` (``in`` with the write scope, ``out`` with report).  An input it sets is
    delivered as its writes (a limited actor's delivery must stay within its reach); an
    output is delivered by the network.  ``deliver`` False: the source delivers itself (a
    simulated channel).  ``event_data`` joins each node's ``nv`` event.
    """
    outcome = Outcome()
    known = _variables(session, {item.node for item in items}, {item.nv for item in items})
    reached = nodes.reached(session, actor, {item.node for item in items if item.node in known})
    latest = micros(now + max_future)
    stamped: dict[tuple[str, str], int] = {}
    checked: list[tuple[int, Value, _Variable, Any, int]] = []
    for index, item in enumerate(items):
        try:
            variable, value, t_us = _checked(
                item, known, reached, may_set, micros(now), latest, stamped
            )
        except LomError as exc:
            outcome.refused.append((index, exc.at((index,))))
            continue
        checked.append((index, item, variable, value, t_us))
    links = _Links(session)
    if deliver:  # the connections of the whole batch in one statement; most have none
        links.fetch({(v.node_pk, v.name) for _, _, v, _, _ in checked})
    plans: list[tuple[int, Value, Any, int, list[_Point]]] = []
    for index, item, variable, value, t_us in checked:
        points = [_Point(variable, value, t_us)]
        if deliver:
            limited = actor if variable.direction == "in" and actor.limited else None
            try:
                points += _deliveries(session, variable, value, t_us, limited, known, links)
            except LomError as exc:
                outcome.refused.append((index, exc.at((index,))))
                continue
        plans.append((index, item, value, t_us, points))
    outcome.refused.sort(key=lambda refused: refused[0])
    if not plans:
        return outcome
    written = [point for *_, points in plans for point in points]
    outcome.etags = _write(session, written, source, now, event_data or {})
    for index, item, value, t_us, points in plans:
        outcome.applied.append(
            Applied(
                index,
                item.node,
                item.nv,
                value,
                from_micros(t_us),
                tuple((p.variable.node, p.variable.name) for p in points[1:]),
            )
        )
    return outcome


def ingest_one(
    session: Session,
    item: Value,
    *,
    actor: Principal,
    direction: Direction,
    source: WriteSource,
    now: datetime,
    max_future: timedelta,
) -> tuple[Applied, str]:
    """One value, set or reported on its own (``PUT .../nv/{name}``, an MQTT message): as
    applied, and its node's new ETag.  A refusal is raised, its fields named as a lone
    write names them (``value``; the variable as ``name``)."""
    outcome = ingest(
        session,
        [item],
        actor=actor,
        may_set=frozenset({direction}),
        source=source,
        now=now,
        max_future=max_future,
    )
    if outcome.refused:
        raise lone(outcome.refused[0][1])
    (applied,) = outcome.applied
    return applied, outcome.etags[item.node]


def lone(error: LomError) -> LomError:
    """An item's refusal (its fields under its index) as a lone write names its fields:
    ``value``, and the variable as ``name``."""
    return error.renamed(lambda loc: _LONE.get(loc[1:], loc[1:]))


_LONE: dict[tuple[str | int, ...], tuple[str | int, ...]] = {("nv",): ("name",)}
"""A batch item's field as a lone write's path names it."""


def _checked(
    item: Value,
    known: dict[str, dict[str, _Variable]],
    reached: set[str],
    may_set: frozenset[Direction],
    now_us: int,
    latest_us: int,
    stamped: dict[tuple[str, str], int],
) -> tuple[_Variable, Any, int]:
    """The item's variable, its value coerced, and its time in microseconds."""
    if item.node not in known or item.node not in reached:
        # one answer for a node that is missing and one out of reach: neither is told
        raise NotFound(f"no node {item.node!r}", loc=("node",))
    variable = known[item.node].get(item.nv)
    if variable is None:
        raise NotFound(f"node {item.node!r} has no network variable {item.nv!r}", loc=("nv",))
    if variable.direction not in may_set:
        raise _DIRECTION_REFUSED[variable.direction](item)
    value = _coerced(variable, item.value, ("value",))
    key = (item.node, item.nv)
    if item.t is None:  # its time of arrival; repeats in one batch keep their order
        t_us = max(now_us, stamped.get(key, now_us - 1) + 1)
    else:
        t_us = micros(item.t)
        if t_us > latest_us:
            raise Invalid(
                f"t {item.t.isoformat()} is further ahead of the server's clock than allowed",
                loc=("t",),
            )
    stamped[key] = max(t_us, stamped.get(key, t_us))
    return variable, value, t_us


def _refuse_input(item: Value) -> LomError:
    return Forbidden(
        f"{item.nv} is an input of {item.node!r}: setting it needs the write scope",
        loc=("nv",),
    )


def _refuse_output(item: Value) -> LomError:
    return ReadOnly(
        f"{item.nv} is an output of {item.node!r}: only its device reports it, with the "
        "report scope",
        loc=("nv",),
    )


_DIRECTION_REFUSED: dict[str, Callable[[Value], LomError]] = {
    "in": _refuse_input,
    "out": _refuse_output,
}
"""Why a caller may not set a variable of each direction."""


def _coerced(variable: _Variable, value: Any, loc: tuple[str, ...]) -> Any:
    if value is None:
        raise Invalid("a value is required", loc=loc)
    standard = snvt.lookup(variable.type)
    return standard.coerce(value, loc=loc) if standard is not None else value


_NV = orm.NetworkVariable


def _of_nodes(dialect: str) -> ClauseElement:
    named = (_NV.node_pk == orm.Node.pk) & _NV.name.in_(each("names", dialect, str))
    return (
        select(orm.Node.pk, orm.Node.id, _NV.name, _NV.direction, _NV.type, orm.Series.pk)
        .select_from(orm.Node)
        .outerjoin(_NV, named)
        .outerjoin(orm.Series, (orm.Series.node_pk == orm.Node.pk) & (orm.Series.name == _NV.name))
        .where(orm.Node.id.in_(each("ids", dialect, str)))
    )


_OF_NODES = Compiled({dialect: _of_nodes(dialect) for dialect in DIALECTS})
"""Some nodes, each with those of its variables that have one of some names, and their
series: a batch names a few variables of each node, which may have dozens."""


def _variables(
    session: Session, node_ids: set[str], names: set[str]
) -> dict[str, dict[str, _Variable]]:
    """The nodes of ``node_ids`` that exist, by id, each with its variables named in
    ``names``, by name."""
    found: dict[str, dict[str, _Variable]] = {}
    if not node_ids:
        return found
    wanted = {"ids": keys_param(sorted(node_ids)), "names": keys_param(sorted(names))}
    for pk, node_id, name, direction, kind, series in _OF_NODES.fetch(session, wanted):
        by_name = found.setdefault(node_id, {})
        if name is not None:
            by_name[name] = _Variable(pk, node_id, name, direction, kind, series)
    return found


def _links(dialect: str) -> ClauseElement:
    connection = orm.Connection
    return (
        select(
            connection.node_pk, connection.source_nv, connection.target_node, connection.target_nv
        )
        .where(
            tuple_(connection.node_pk, connection.source_nv).in_(each("sources", dialect, int, str))
        )
        .order_by(connection.node_pk, connection.source_nv, connection.position)
    )


_LINKS = Compiled({dialect: _links(dialect) for dialect in DIALECTS})


class _Links:
    """The connections from variables, read a batch at a time and kept for the batch."""

    def __init__(self, session: Session) -> None:
        self.session = session
        self.known: dict[tuple[int, str], list[tuple[str, str]]] = {}

    def fetch(self, sources: set[tuple[int, str]]) -> None:
        wanted = sorted(sources - set(self.known))
        if not wanted:
            return
        self.known.update((source, []) for source in wanted)
        for pk, name, node, nv in _LINKS.fetch(self.session, {"sources": keys_param(wanted)}):
            self.known[(pk, name)].append((node, nv))

    def of(self, node_pk: int, name: str) -> list[tuple[str, str]]:
        if (node_pk, name) not in self.known:
            self.fetch({(node_pk, name)})
        return self.known[(node_pk, name)]


def _deliveries(
    session: Session,
    variable: _Variable,
    value: Any,
    t_us: int,
    limited: Principal | None,
    known: dict[str, dict[str, _Variable]],
    connections: _Links,
) -> list[_Point]:
    """The points ``value`` makes along the connections from ``variable``, hop by hop.

    ``limited``: the writer whose reach every target must be in."""
    out: list[_Point] = []
    seen = {(variable.node, variable.name)}
    queue = deque([(variable, 1)])
    while queue:
        source, hops = queue.popleft()
        links = connections.of(source.node_pk, source.name)
        if not links:
            continue
        unread = {(node, name) for node, name in links if name not in known.get(node, {})}
        if unread:  # the variables of the batch's nodes it named are known; not these
            more = _variables(session, {node for node, _ in unread}, {n for _, n in unread})
            for node_id, by_name in more.items():
                known.setdefault(node_id, {}).update(by_name)
        if limited is not None:
            reached = nodes.reached(session, limited, {node for node, _ in links})
            for node_id, name in links:
                if node_id not in reached:  # its own connection: naming it tells nothing new
                    raise Forbidden(
                        f"the value would be delivered along a connection to {node_id}/{name}, "
                        "which this token does not reach",
                        loc=("value",),
                    )
        for node_id, name in links:
            if (node_id, name) in seen:
                continue
            if hops > MAX_HOPS:
                raise Invalid(
                    f"connections from {variable.node}/{variable.name} go deeper than "
                    f"{MAX_HOPS} hops",
                    loc=("nv",),
                )
            seen.add((node_id, name))
            target = known.get(node_id, {}).get(name)
            if target is None:
                raise NotFound(
                    f"a connection leads to {node_id}/{name}, which does not exist", loc=("nv",)
                )
            try:
                delivered = _coerced(target, value, ("value",))
            except Invalid as exc:
                raise Invalid(
                    f"{node_id}/{name}, connected to it, refuses the value: {exc.message}",
                    loc=("value",),
                ) from None
            out.append(_Point(target, delivered, t_us))
            queue.append((target, hops + 1))
    return out


# -- writing ----------------------------------------------------------------------------

_NODES = cast(Table, orm.Node.__table__)
_VERSIONS = cast(Table, orm.NodeVersion.__table__)
_VARIABLES = cast(Table, orm.NetworkVariable.__table__)
_SERIES = cast(Table, orm.Series.__table__)
_POINTS = cast(Table, orm.SeriesPoint.__table__)
_LOCK = {
    dialect: select(_VERSIONS.c.node_pk, _NODES.c.id, _VERSIONS.c.revision, _NODES.c.created_at)
    .select_from(orm.VERSIONED)
    .where(_VERSIONS.c.node_pk.in_(each("pks", dialect, int)))
    .order_by(_VERSIONS.c.node_pk)
    .with_for_update(of=_VERSIONS)
    for dialect in DIALECTS
}
"""The versions of the nodes a batch writes, locked (read through the session: their times
as times).  A model edit locks the version too (storage.nodes.lock), so the two queue;
the wide row is left alone."""
_MOVE = Compiled(
    {
        dialect: update(_VERSIONS)
        .where(_VERSIONS.c.node_pk.in_(each("pks", dialect, int)))
        .values(revision=_VERSIONS.c.revision + literal_column("1"), updated_at=bindparam("u"))
        for dialect in DIALECTS
    }
)
"""Each node's revision moved, once a batch: a narrow row rewritten, not the node's."""
_CURRENT_COLUMNS = {
    "p": _VARIABLES.c.node_pk,
    "n": _VARIABLES.c.name,
    "v": _VARIABLES.c.value,
    "u": _VARIABLES.c.updated_at,
}
"""The parameters of a current value's update, and the columns they are typed as."""


def _current(p: Any, n: Any, v: Any, u: Any) -> ClauseElement:
    return (
        update(_VARIABLES)
        .where(
            _VARIABLES.c.node_pk == p,
            _VARIABLES.c.name == n,
            # a late value joins the series; the current value is the latest
            or_(_VARIABLES.c.updated_at.is_(None), _VARIABLES.c.updated_at <= u),
        )
        .values(value=v, updated_at=u)
    )


def _current_postgresql() -> ClauseElement:
    rows = unnested(_CURRENT_COLUMNS)
    return _current(*(typed(rows, name, c) for name, c in _CURRENT_COLUMNS.items()))


_CURRENT = Bulk(
    _current(bindparam("p"), bindparam("n"), bindparam("v"), bindparam("u")),
    _current_postgresql(),
    list(_CURRENT_COLUMNS),
)
_POINT_COLUMNS = ("series", "t_us", "num", "value", "source")


def _upsert(statement: Any) -> Insert:
    """``statement`` (the dialect's own insert) as the upsert of points."""
    return cast(
        Insert,
        statement.on_conflict_do_update(
            index_elements=[_POINTS.c.series, _POINTS.c.t_us],
            set_={c: statement.excluded[c] for c in ("num", "value", "source")},
        ),
    )


_APPEND = Bulk(
    _upsert(sqlite.insert(_POINTS)),
    _upsert(
        postgresql.insert(_POINTS).from_select(
            _POINT_COLUMNS, unnested_rows(_POINTS, _POINT_COLUMNS)
        )
    ),
    _POINT_COLUMNS,
)
"""A point at a time its series holds already replaces it (the last one sent wins)."""
_NEW_SERIES: dict[str, Insert] = {
    "postgresql": postgresql.insert(_SERIES).on_conflict_do_nothing(),
    "sqlite": sqlite.insert(_SERIES).on_conflict_do_nothing(),
}


def series_ids(
    session: Session, pairs: set[tuple[int, str]], *, create: bool
) -> dict[tuple[int, str], int]:
    """The series of ``(node pk, variable)`` pairs, made where missing when ``create``."""
    if not pairs:
        return {}
    wanted = sorted(pairs)

    def found() -> dict[tuple[int, str], int]:
        out: dict[tuple[int, str], int] = {}
        for chunk in rows.chunks(wanted, 2000):
            for pk, node_pk, name in session.execute(
                select(_SERIES.c.pk, _SERIES.c.node_pk, _SERIES.c.name).where(
                    tuple_(_SERIES.c.node_pk, _SERIES.c.name).in_(chunk)
                )
            ):
                out[(node_pk, name)] = pk
        return out

    known = found()
    missing = [{"node_pk": p, "name": n} for p, n in wanted if (p, n) not in known]
    if missing and create:
        session.execute(_NEW_SERIES[session.get_bind().dialect.name], missing)
        known = found()
    return known


def _write(
    session: Session,
    points: list[_Point],
    source: WriteSource,
    now: datetime,
    event_data: Mapping[str, Any],
) -> dict[str, str]:
    """Write ``points``: series, current values, each node's revision and ``nv`` event."""
    by_pk: dict[int, str] = {p.variable.node_pk: p.variable.node for p in points}
    # locked in pk order, as every writer of several nodes' values is, so two never deadlock
    dialect = session.get_bind().dialect.name
    locked = session.execute(_LOCK[dialect], {"pks": keys_param(sorted(by_pk))}).all()
    known: dict[tuple[int, str], int | None] = {
        (p.variable.node_pk, p.variable.name): p.variable.series for p in points
    }
    series = {key: pk for key, pk in known.items() if pk is not None}
    if len(series) < len(known):  # the first values of variables: their series are made
        series.update(series_ids(session, set(known) - set(series), create=True))
    appended: dict[tuple[int, int], dict[str, Any]] = {}
    newest: dict[tuple[int, str], _Point] = {}
    for point in points:  # in the order given: at one time, the last one wins
        key = (point.variable.node_pk, point.variable.name)
        appended[(series[key], point.t_us)] = {
            "series": series[key],
            "t_us": point.t_us,
            "num": number_of(point.value),
            "value": point.value,
            "source": source,
        }
        held = newest.get(key)
        if held is None or point.t_us >= held.t_us:
            newest[key] = point
    # live points wait for the rollups' catch-up; those at or before its mark join now
    mark = rollups.mark(session)
    late = [key for key in appended if key[1] <= mark]
    replaced = rollups.stored_keys(session, late)
    _APPEND.run(session, [row | {"value": json_param(row["value"])} for row in appended.values()])
    rollups.add(session, [appended[key] for key in late], replaced)
    _CURRENT.run(
        session,
        [
            {
                "p": p.variable.node_pk,
                "n": p.variable.name,
                "v": json_param(p.value),
                "u": time_param(dialect, from_micros(p.t_us)),
            }
            for p in newest.values()
        ],
    )
    moved = time_param(dialect, now)
    _MOVE.once(session, {"pks": keys_param(sorted(by_pk)), "u": moved})
    changed: dict[str, dict[str, Any]] = {}
    for point in sorted(newest.values(), key=lambda p: p.t_us):
        changed.setdefault(point.variable.node, {})[point.variable.name] = point.value
    for node_id, values in changed.items():
        events.emit(
            session,
            events.node_topic(node_id),
            "nv",
            {**event_data, "node": node_id, "values": {node_id: values}, "source": source},
        )
    return {node_id: nodes.etag(revision + 1, created) for _, node_id, revision, created in locked}


def current(session: Session, wanted: list[tuple[str, str]]) -> list[tuple[int, Any]]:
    """The current values of the ``(node, variable)`` pairs ``wanted``: ``(index, value)``
    pairs, ``index`` into ``wanted``, for those that hold one."""
    if not wanted:
        return []
    position = {pair: i for i, pair in enumerate(wanted)}
    found = session.execute(
        select(_NODES.c.id, _VARIABLES.c.name, _VARIABLES.c.value)
        .join(_NODES, _NODES.c.pk == _VARIABLES.c.node_pk)
        .where(_NODES.c.id.in_(sorted({node for node, _ in wanted})))
    )
    return [
        (position[(node, name)], value)
        for node, name, value in found
        if (node, name) in position and value is not None
    ]


# -- documents behind their values --------------------------------------------------------

_BEHIND = (
    select(
        _NODES.c.pk,
        _NODES.c.document,
        _VERSIONS.c.revision,
        _VERSIONS.c.updated_at,
        CURRENT_VALUES,
    )
    .select_from(orm.VERSIONED)
    .where(_VERSIONS.c.rendered_revision != _VERSIONS.c.revision)
    .order_by(_VERSIONS.c.node_pk)
    .limit(bindparam("n"))
    .with_for_update(key_share=True, skip_locked=True)
)
"""Documents behind their values, each node's row and version locked as a model edit locks
them (storage.nodes.lock), those free now: no ingest moves them meanwhile.  Holding the
version alone, a refresh writing the document would wait for an edit that holds the row
and waits for the version."""
_RENDERED = (
    update(_NODES)
    .where(_NODES.c.pk == bindparam("p"))
    .values(document=bindparam("d"), lom_offset=bindparam("o"))
)
_RENDERED_AT = (
    update(_VERSIONS)
    .where(and_(_VERSIONS.c.node_pk == bindparam("p"), _VERSIONS.c.revision == bindparam("r")))
    .values(rendered_revision=bindparam("r"))
)


def refresh(session: Session, limit: int) -> int:
    """Render again up to ``limit`` documents behind their values; how many were.

    Locked rows are skipped (on PostgreSQL): an ingest holding one is about to move it
    again, and another process may be refreshing it."""
    found = session.execute(_BEHIND, {"n": limit}).all()
    if not found:
        return 0
    written = []
    for pk, document, revision, updated_at, current in found:
        body, offset = overlay(document, revision, updated_at, current or [])
        written.append({"p": pk, "r": revision, "d": body, "o": offset})
    session.execute(_RENDERED, written)
    session.execute(_RENDERED_AT, written)
    return len(written)
