"""Requests per second per caller, counted by their cost: token buckets.

A bucket holds up to ``burst`` request-equivalents and refills at ``rate`` a
second, so a client may be quick for a moment and steady for ever, but not
quick for ever.  Admitting a request takes one; a route whose work costs more
says so in ``request.state.cost`` (see :data:`COST_UNIT`), and the rest is
debited after it answered: the bucket may go below zero, and the caller waits
until it is paid off.

:class:`RateLimiter` keeps its buckets in the process.  :class:`SharedRate`
(PostgreSQL) shares them between every process on one database without a
round trip a request: a process takes a *share* of ``chunk`` requests from
the caller's row in ``rate_buckets`` in one UPSERT, spends it locally, and
settles what is left (and any debt) every ``sync_s``; bench/rate_share.py
measured the choice.  A caller so gets the rate once, however many
processes answer it, give or take one share a process.  On SQLite (and with
``LOM_RATE_SYNC_MS=0``) each process keeps its own buckets: several workers
there give a caller the rate once each.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Final

from sqlalchemy import Float, String, bindparam, func
from sqlalchemy.dialects.postgresql import insert

from storage import orm
from storage.db import Database
from storage.runtime.waited import run_to_end

log = logging.getLogger(__name__)
MAX_BUCKETS = 65_536
"""Past this many callers the full, idle buckets are dropped (a full bucket is no state)."""
COST_UNIT: Final = "request-equivalents"
"""What ``request.state.cost`` counts: 1.0 is an ordinary request (what admitting it took).
A route sets it, after its work, to what that work was worth (e.g. node visits / 1000)."""
MAX_COST: Final = 1e6
"""A cost above this is taken as this much (a bug's infinity must not lock a caller out
for ever)."""


def extra_cost(state: Mapping[str, Any] | None) -> float:
    """What a finished request costs beyond the one it was admitted for (never negative)."""
    if not state:
        return 0.0
    cost = state.get("cost")
    if not isinstance(cost, int | float) or isinstance(cost, bool) or math.isnan(cost):
        return 0.0
    return min(float(cost), MAX_COST) - 1.0 if cost > 1.0 else 0.0


class RateLimiter:
    """Token buckets kept in this process."""

    def __init__(
        self, rate: float, burst: int, *, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.rate = rate
        self.burst = burst
        self.clock = clock
        self._buckets: dict[str, tuple[float, float]] = {}
        """caller -> (requests left, when it was counted)"""
        self._lock = threading.Lock()

    def take(self, key: str) -> int:
        """0 when ``key`` may go now, else the whole seconds until it may (Retry-After)."""
        now = self.clock()
        with self._lock:
            left = self._level(key, now)
            if left >= 1.0:
                self._buckets[key] = (left - 1.0, now)
                if len(self._buckets) > MAX_BUCKETS:
                    self._prune(now)
                return 0
            self._buckets[key] = (left, now)
            return max(1, math.ceil((1.0 - left) / self.rate))

    def charge(self, key: str, amount: float) -> None:
        """Debit ``amount`` more (a request's cost past the one admitted): may go negative."""
        if amount <= 0:
            return
        now = self.clock()
        with self._lock:
            self._buckets[key] = (self._level(key, now) - amount, now)

    async def take_async(self, key: str) -> int:
        return self.take(key)

    async def charge_async(self, key: str, amount: float) -> None:
        self.charge(key, amount)

    def _level(self, key: str, now: float) -> float:
        left, then = self._buckets.get(key, (float(self.burst), now))
        return min(float(self.burst), left + (now - then) * self.rate)

    def _prune(self, now: float) -> None:
        full = [
            k
            for k, (left, then) in self._buckets.items()
            if left + (now - then) * self.rate >= self.burst
        ]
        for k in full:
            del self._buckets[k]


@dataclass(slots=True)
class _Share:
    left: float = 0.0
    """Requests of the shared bucket this process holds for the caller."""
    debt: float = 0.0
    """Cost spent past the share, not yet told to the database."""
    empty_until: float = 0.0
    """The shared bucket was empty: no point asking again before this (monotonic)."""
    taken_at: float = 0.0
    level: float = 0.0
    """The shared bucket's level after this process last took from it."""
    refilling: bool = False


_BUCKET = orm.RateBucket


class SharedRate:
    """Buckets shared through PostgreSQL's ``rate_buckets``, spent a share at a time."""

    def __init__(
        self,
        database: Database,
        rate: float,
        burst: int,
        *,
        chunk: int | None = None,
        sync_s: float = 0.2,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.database = database
        self.rate = rate
        self.burst = burst
        # a share small enough that what other processes hold stays a small part of a burst
        self.chunk = float(chunk or max(1, min(burst // 8, math.ceil(rate * sync_s))))
        self.sync_s = sync_s
        self.clock = clock
        self._shares: dict[str, _Share] = {}
        self._locks: dict[str, asyncio.Lock] = {}
        self._settler: asyncio.Task[None] | None = None
        self._take, self._give_back_statement = self._statements()

    async def take_async(self, key: str) -> int:
        """0 when ``key`` may go now, else the whole seconds until it may (Retry-After)."""
        share = self._shares.get(key)
        if share is not None and share.left >= 1.0:
            share.left -= 1.0  # the common case: no await, no database
            if share.left < self.chunk / 2 and share.level >= 1.0 and not share.refilling:
                share.refilling = True  # the next share is asked for before this one is out
                asyncio.get_running_loop().create_task(self._refill(key, share))
            return 0
        lock = self._locks.setdefault(key, asyncio.Lock())
        async with lock:
            share = self._shares.setdefault(key, _Share())
            if share.left >= 1.0:
                share.left -= 1.0
                return 0
            now = self.clock()
            if now < share.empty_until:
                return max(1, math.ceil(share.empty_until - now))
            try:
                level = await self._fetch(key, share)
            except Exception:  # the database away: admit, as the rest of the request decides
                log.warning("could not take from the shared rate bucket", exc_info=True)
                return 0
            if share.left >= 1.0:
                share.left -= 1.0
                return 0
            wait = (1.0 - share.left - level) / self.rate
            share.empty_until = now + wait
            return max(1, math.ceil(wait - 1e-6))

    async def _fetch(self, key: str, share: _Share) -> float:
        """Take the next share (and tell the debt) for ``key``; the bucket's level after."""
        debt, share.debt = share.debt, 0.0
        # a cancelled caller goes only once its settlement has ended, which took the debt:
        # only a failed settlement leaves it owed
        try:
            granted, level = await run_to_end(self._settle, key, self.chunk + debt)
        except Exception:
            share.debt += debt
            raise
        share.left += granted
        share.taken_at, share.level = self.clock(), level
        self._ensure_settler()
        return level

    async def _refill(self, key: str, share: _Share) -> None:
        try:
            async with self._locks.setdefault(key, asyncio.Lock()):
                if self._shares.get(key) is share and share.left < self.chunk / 2:
                    await self._fetch(key, share)
        except Exception:
            log.warning("could not refill the shared rate bucket", exc_info=True)
        finally:
            share.refilling = False

    take = take_async  # the same name as RateLimiter's, for Authenticate

    async def charge_async(self, key: str, amount: float) -> None:
        if amount <= 0:
            return
        share = self._shares.setdefault(key, _Share())
        share.left -= amount
        if share.left < 0:
            share.debt += -share.left
            share.left = 0.0
        self._ensure_settler()

    def _statements(self) -> tuple[Any, Any]:
        """The take and the give-back, built once (building one costs more than running it)."""
        # the transaction's time: one instant for every use in the statement
        now = func.extract("epoch", func.now())
        level = func.least(self.burst, _BUCKET.level + (now - _BUCKET.at) * self.rate)
        debt, ask = bindparam("debt", type_=Float), bindparam("ask", type_=Float)
        granted = func.least(func.greatest(level - debt, 0.0), ask)
        new = {
            "key": bindparam("key", type_=String),
            "level": bindparam("new_level", type_=Float),
            "granted": bindparam("new_granted", type_=Float),
            "at": now,
        }
        take = (
            insert(_BUCKET)
            .values(new)
            .on_conflict_do_update(
                index_elements=[_BUCKET.key],
                set_={"level": level - debt - granted, "granted": granted, "at": now},
            )
            .returning(_BUCKET.granted, _BUCKET.level)
        )
        unused = bindparam("unused", type_=Float)
        give_back = (
            insert(_BUCKET)
            .values(new)
            .on_conflict_do_update(
                index_elements=[_BUCKET.key],
                set_={
                    "level": func.least(self.burst, level + unused) - debt,
                    "granted": 0.0,
                    "at": now,
                },
            )
        )
        return take, give_back

    def _settle(self, key: str, want: float) -> tuple[float, float]:
        """Take up to ``want`` (of which all but ``chunk`` is debt: taken whatever the level)
        from the caller's bucket; (what was granted to spend, the level left)."""
        debt = max(0.0, want - self.chunk)
        ask = want - debt
        first = min(ask, max(self.burst - debt, 0.0))  # a caller new to the table: full
        params = {
            "key": key,
            "debt": debt,
            "ask": ask,
            "new_level": self.burst - debt - first,
            "new_granted": first,
        }
        # Core on the engine, not an ORM session: a third of the time (bench/rate_share.py)
        with self.database.engine.begin() as connection:
            got, left = connection.execute(self._take, params).one()
        return float(got), float(left)

    def _give_back(self, key: str, unused: float, debt: float) -> None:
        """Return ``unused`` requests of a share (and pay ``debt``) to the caller's bucket."""
        params = {
            "key": key,
            "debt": debt,
            "unused": unused,
            "new_level": self.burst - debt,
            "new_granted": 0.0,
        }
        with self.database.engine.begin() as connection:
            connection.execute(self._give_back_statement, params)

    def _ensure_settler(self) -> None:
        if self._settler is None or self._settler.done():
            self._settler = asyncio.get_running_loop().create_task(self._settle_loop())

    async def _settle_loop(self) -> None:
        """Every ``sync_s``, hand back shares held that long and tell debts; ends when idle."""
        while self._shares:
            await asyncio.sleep(self.sync_s)
            now = self.clock()
            for key, share in list(self._shares.items()):
                if share.debt <= 0 and now - share.taken_at < self.sync_s:
                    continue
                lock = self._locks.setdefault(key, asyncio.Lock())
                async with lock:
                    unused, debt = share.left, share.debt
                    share.left = share.debt = 0.0
                    try:
                        await run_to_end(self._give_back, key, unused, debt)
                    except Exception:  # the database away: keep the share for next time
                        share.left, share.debt = share.left + unused, share.debt + debt
                        log.warning("could not settle the rate bucket", exc_info=True)
                        continue
                    if share.empty_until <= now:
                        del self._shares[key]
                        self._locks.pop(key, None)

    async def aclose(self) -> None:
        if self._settler is not None:
            self._settler.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._settler
