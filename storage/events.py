"""The event log: what changed, in commit order, for every process to read.

A writer calls :func:`emit` inside its transaction.  The entries are written
just before the commit, under a lock (PostgreSQL: a transaction-level
advisory lock; SQLite serialises its writers already), so ``seq`` order is
commit order: a reader that has seen entry n has seen every entry before
it, whichever process wrote them.  That makes ``seq`` a resumable position
(an SSE ``Last-Event-ID``) for any set of topics.  Taking the lock at commit,
after every row lock the transaction holds, means it can never close a
deadlock cycle.

On PostgreSQL the commit also NOTIFYs every process's hub (storage.runtime.hub);
the committing process wakes its own hub through ``Database.wake``.  Old
entries are pruned by storage.runtime.housekeeping, from one process.

Topics: ``node/<id>`` (``lom`` changes and ``nv`` values of one node),
``run/<id>`` (a simulation's ``pose``, ``bandwidth`` and ``state``),
``tokens`` (revocations), ``control/<run>`` and ``reply/<key>`` (calls
forwarded to a run's leader).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from typing import Any, Literal, cast

import orjson
from sqlalchemy import String, Table, Text, bindparam, event, func, insert, select, type_coerce
from sqlalchemy import cast as sql_cast
from sqlalchemy.orm import Session

from storage import orm
from storage.compiled import Bulk, json_param, time_param, unnested_rows
from storage.types import utcnow

CHANNEL = "lom_events"
"""The NOTIFY channel's prefix; the schema follows, after a colon."""
LOCK_KEY = 0x4C4F4D45
"""The advisory lock that orders appends ("LOME")."""
PENDING = "lom_events_pending"
EMITTED = "lom_events_emitted"
WAKE = "lom_wake"
"""``session.info`` key of the callable that wakes this process's hub after a commit."""

_EVENTS = cast(Table, orm.Event.__table__)
_FIELDS = ("topic", "kind", "data", "at")
_INSERT = Bulk(
    insert(_EVENTS).values({c: bindparam(c) for c in _FIELDS}),
    insert(_EVENTS).from_select(_FIELDS, unnested_rows(_EVENTS, _FIELDS)),  # seq in order
    _FIELDS,
)


def node_topic(node_id: str) -> str:
    return f"node/{node_id}"


def run_topic(run_id: str) -> str:
    return f"run/{run_id}"


TOKENS = "tokens"
WriteSource = Literal["rest", "mqtt", "sim", "emulated"]
"""How a network variable's value came, in its ``nv`` event and its series: an API call, a
message to the MQTT bridge, a simulation's frame, or a performance model running in a
device's place."""


class Entry:
    """One entry of the log.  Its data and time may come as the driver read them (SQLite's
    text) and are decoded when first asked for: every process reads every entry, and most
    of them nothing in it wants (a batch of values is an entry a node)."""

    __slots__ = ("_at", "_data", "kind", "seq", "topic")

    def __init__(
        self, seq: int, topic: str, kind: str, data: dict[str, Any] | str, at: datetime | str
    ) -> None:
        self.seq, self.topic, self.kind = seq, topic, kind
        self._data, self._at = data, at

    @property
    def data(self) -> dict[str, Any]:
        if isinstance(self._data, str):
            self._data = orjson.loads(self._data)
        return cast(dict[str, Any], self._data)

    @property
    def at(self) -> datetime:
        """When it was written (UTC)."""
        if isinstance(self._at, str):  # SQLite's text, as SQLAlchemy writes a UTC time
            self._at = datetime.fromisoformat(self._at).replace(tzinfo=UTC)
        elif self._at.tzinfo is not UTC:
            self._at = self._at.astimezone(UTC)
        return self._at

    def _key(self) -> tuple[Any, ...]:
        return (self.seq, self.topic, self.kind, self.data, self.at)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Entry) and self._key() == other._key()

    __hash__ = None  # type: ignore[assignment]  # its data is a dict

    def __repr__(self) -> str:
        return f"Entry({self.seq}, {self.topic!r}, {self.kind!r}, {self.data!r}, {self.at!r})"


def emit(session: Session, topic: str, kind: str, data: dict[str, Any]) -> None:
    """Append an entry when ``session``'s transaction commits (and never if it does not)."""
    session.info.setdefault(PENDING, []).append((topic, kind, data))


@contextmanager
def savepoint(session: Session) -> Iterator[None]:
    """A savepoint of ``session`` whose rollback also forgets the entries emitted in it (a
    savepoint's rollback is not the transaction's: :func:`_forget` does not hear it)."""
    mark = len(session.info.get(PENDING, ()))
    try:
        with session.begin_nested():
            yield
    except BaseException:
        del session.info.get(PENDING, [])[mark:]
        raise


@event.listens_for(Session, "before_commit")
def _append(session: Session) -> None:
    if session.in_nested_transaction():  # a savepoint released: the entries wait for the
        return  # transaction's commit (the lock below would be held from here until then)
    pending = session.info.pop(PENDING, None)
    if not pending:
        return
    connection = session.connection()
    postgres = connection.dialect.name == "postgresql"
    if postgres:  # keyed by schema: servers sharing a database in two schemas do not meet
        connection.execute(
            select(func.pg_advisory_xact_lock(LOCK_KEY, func.hashtext(func.current_schema())))
        )
    at = time_param(connection.dialect.name, utcnow())
    _INSERT.run(
        session,
        [{"topic": t, "kind": k, "data": json_param(d), "at": at} for t, k, d in pending],
    )
    if postgres:  # delivered at commit; one a transaction, whatever it appended
        connection.execute(select(func.pg_notify(CHANNEL + ":" + func.current_schema(), "")))
    session.info[EMITTED] = True


@event.listens_for(Session, "after_commit")
def _wake(session: Session) -> None:
    if session.info.pop(EMITTED, False) and (wake := session.info.get(WAKE)) is not None:
        wake()


@event.listens_for(Session, "after_rollback")
def _forget(session: Session) -> None:
    if session.in_nested_transaction():  # a savepoint's: :func:`savepoint` forgets its own
        return
    session.info.pop(PENDING, None)
    session.info.pop(EMITTED, None)


_READ = select(
    _EVENTS.c.seq,
    _EVENTS.c.topic,
    _EVENTS.c.kind,
    # as text (PostgreSQL's driver would decode the JSON of every entry), the time as the
    # driver gives it: no result processing (Entry decodes what is asked for)
    sql_cast(_EVENTS.c.data, Text),
    type_coerce(_EVENTS.c.at, String),
)


def after(
    session: Session, seq: int, *, topics: frozenset[str] | None = None, limit: int = 1000
) -> list[Entry]:
    """Entries past ``seq`` (of ``topics``, or all), in order, at most ``limit``."""
    query = _READ.where(_EVENTS.c.seq > seq)
    if topics is not None:
        query = query.where(_EVENTS.c.topic.in_(sorted(topics)))
    found = session.execute(query.order_by(_EVENTS.c.seq).limit(limit))
    return [Entry(*row) for row in found]


def newest(
    session: Session, seq: int, upto: int, *, topics: frozenset[str] | None, limit: int
) -> list[Entry]:
    """The last ``limit`` entries in ``(seq, upto]`` (of ``topics``, or all), in order."""
    query = _READ.where(_EVENTS.c.seq > seq, _EVENTS.c.seq <= upto)
    if topics is not None:
        query = query.where(_EVENTS.c.topic.in_(sorted(topics)))
    found = session.execute(query.order_by(_EVENTS.c.seq.desc()).limit(limit))
    return [Entry(*row) for row in reversed(found.all())]


def last_seq(session: Session) -> int:
    return int(session.scalar(select(func.coalesce(func.max(_EVENTS.c.seq), 0))) or 0)
