"""Each process's reader of the event log, fanning entries out to its subscribers.

One task per process reads the log past the last entry it handed out and
gives each new entry, in order, to every subscription that wants it.  It
wakes when this process commits events, when PostgreSQL NOTIFYs a commit of
any process, and every ``poll_s`` besides (how SQLite processes hear each
other, and a net under a dropped LISTEN connection).

A subscription that asks for entries after ``seq`` gets those from the log
first, then the live ones, with nothing lost or repeated between: replay and
hand-out never interleave.  A subscriber that falls ``size`` entries behind
is ended, marked ``lagged``, rather than holding memory for it; a stream
client resumes from its last id and replays the rest from the log.  The log
is pruned by storage.runtime.housekeeping, from one process.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field

import psycopg
from psycopg import sql
from sqlalchemy.exc import OperationalError

from storage import events
from storage.db import Database
from storage.events import Entry
from storage.runtime.waited import run_to_end

log = logging.getLogger(__name__)

READ_BATCH = 1000
REPLAY_LIMIT = 20_000
"""The most entries one subscription replays, the newest: a client further behind resumes
with a gap rather than a flood."""
QUEUE = 1024
RECONNECT_S = 1.0


@dataclass(eq=False, slots=True)
class Subscription:
    """Entries of ``topics`` (None: all) after ``floor``; iterate it, close it when done."""

    topics: frozenset[str] | None
    floor: int
    queue: asyncio.Queue[Entry | None] = field(default_factory=lambda: asyncio.Queue(QUEUE))
    lagged: bool = False
    closed: bool = False

    def wants(self, entry: Entry) -> bool:
        return entry.seq > self.floor and (self.topics is None or entry.topic in self.topics)

    def offer(self, entry: Entry) -> None:
        if self.closed:
            return
        self.floor = entry.seq
        if self.queue.full():
            self.lagged = True
            self.end()
            return
        self.queue.put_nowait(entry)

    def end(self) -> None:
        if not self.closed:
            self.closed = True
            if self.queue.full():
                self.queue.get_nowait()  # room for the end mark, whatever is lost
            self.queue.put_nowait(None)

    async def get(self, timeout: float | None = None) -> Entry | None:
        """The next entry; None at the end; TimeoutError if none comes within ``timeout``."""
        async with asyncio.timeout(timeout):
            return await self.queue.get()

    def __aiter__(self) -> AsyncIterator[Entry]:
        return self._iterate()

    async def _iterate(self) -> AsyncIterator[Entry]:
        while (entry := await self.queue.get()) is not None:
            yield entry


Listener = Callable[[Entry], None]


class Hub:
    def __init__(self, database: Database, *, poll_s: float) -> None:
        self.database = database
        self.poll_s = poll_s
        self.last = 0
        """The last entry handed out."""
        self._subscriptions: set[Subscription] = set()
        self._listeners: list[tuple[Callable[[Entry], bool], Listener]] = []
        self._wake = asyncio.Event()
        self._handing = asyncio.Lock()
        self._tasks: list[asyncio.Task[None]] = []
        self._loop: asyncio.AbstractEventLoop | None = None

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self.last = await run_to_end(self._last_seq)
        self.database.on_events.append(self.wake)
        self._tasks.append(asyncio.create_task(self._read_forever()))
        if self.database.postgres:
            self._tasks.append(asyncio.create_task(self._listen_forever()))

    async def aclose(self) -> None:
        if self.wake in self.database.on_events:
            self.database.on_events.remove(self.wake)
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks.clear()
        for subscription in list(self._subscriptions):
            subscription.end()

    def wake(self) -> None:
        """Read the log soon; safe from any thread."""
        if self._loop is not None and not self._loop.is_closed():
            self._loop.call_soon_threadsafe(self._wake.set)

    # -- subscribing -----------------------------------------------------------------------

    async def subscribe(
        self, topics: frozenset[str] | None = None, *, after: int | None = None
    ) -> Subscription:
        """Entries from now on; with ``after``, first those of the log past it."""
        async with self._handing:
            if after is None or after >= self.last:
                subscription = Subscription(topics, self.last if after is None else after)
            else:
                start = max(after, 0)
                found = await run_to_end(self._replay, start, topics)
                queue: asyncio.Queue[Entry | None] = asyncio.Queue(QUEUE + len(found))
                subscription = Subscription(topics, start, queue)
                for entry in found:
                    subscription.offer(entry)
                subscription.floor = max(subscription.floor, self.last)
            self._subscriptions.add(subscription)
            return subscription

    def unsubscribe(self, subscription: Subscription) -> None:
        self._subscriptions.discard(subscription)
        subscription.closed = True

    def listen(self, wants: Callable[[Entry], bool], listener: Listener) -> None:
        """Call ``listener`` on the event loop with each entry it ``wants`` (it must not block);
        a pair already listening is not added again (a start tried twice)."""
        if (wants, listener) not in self._listeners:
            self._listeners.append((wants, listener))

    def unlisten(self, wants: Callable[[Entry], bool], listener: Listener) -> None:
        """Stop calling ``listener`` (its owner is closing); a pair not listening is let be."""
        if (wants, listener) in self._listeners:
            self._listeners.remove((wants, listener))

    async def sync(self) -> None:
        """Hand out every entry committed before this call: a barrier for read-your-writes."""
        await self._read_once()

    # -- reading ---------------------------------------------------------------------------

    def _last_seq(self) -> int:
        with self.database.read() as session:
            return events.last_seq(session)

    def _replay(self, after: int, topics: frozenset[str] | None) -> list[Entry]:
        with self.database.read() as session:
            return events.newest(session, after, self.last, topics=topics, limit=REPLAY_LIMIT)

    def _read(self, after: int) -> list[Entry]:
        with self.database.read() as session:
            return events.after(session, after, limit=READ_BATCH)

    async def _read_once(self) -> int:
        async with self._handing:
            found = await run_to_end(self._read, self.last)
            for entry in found:
                self.last = entry.seq
                for subscription in list(self._subscriptions):
                    if subscription.closed:
                        self._subscriptions.discard(subscription)
                    elif subscription.wants(entry):
                        subscription.offer(entry)
                for wants, listener in self._listeners:
                    if wants(entry):
                        listener(entry)
            return len(found)

    async def _read_forever(self) -> None:
        while True:
            # asyncio.timeout, not wait_for: 3.11's wait_for can swallow a cancellation that
            # meets a wake-up, and the process would never stop
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self.poll_s):
                    await self._wake.wait()
            self._wake.clear()
            try:
                while await self._read_once() == READ_BATCH:
                    pass
            except OperationalError as exc:  # the database is away: try again at the next wake
                log.warning("the event log could not be read: %s", exc)
                await asyncio.sleep(RECONNECT_S)

    async def _listen_forever(self) -> None:
        url = self.database.engine.url.set(drivername="postgresql")
        conninfo = url.render_as_string(hide_password=False)
        while True:
            try:
                async with await psycopg.AsyncConnection.connect(
                    conninfo, autocommit=True
                ) as connection:
                    found = await (await connection.execute("SELECT current_schema()")).fetchone()
                    channel = f"{events.CHANNEL}:{found[0] if found else 'public'}"
                    await connection.execute(sql.SQL("LISTEN {}").format(sql.Identifier(channel)))
                    self._wake.set()  # whatever was committed while not listening
                    async for _ in connection.notifies():
                        self._wake.set()
            except psycopg.Error as exc:
                log.warning("the event log's LISTEN connection failed: %s", exc)
                await asyncio.sleep(RECONNECT_S)
