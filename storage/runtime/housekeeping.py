"""Housekeeping: old rows pruned and unreferenced blobs collected, by one process at a time.

Every ``series_rollup_every_s`` the process holding the housekeeping lease
(storage.runtime.leases, a number no run uses) catches the rollups up with
the points (storage.rollups.catch_up).  Every ``housekeeping_every_s`` each
process tries the lease; the one holding it makes a pass:

* the event log past ``event_retention_s``;
* adjacency changes past ``adjacency_retention_s``.  A route graph catches up
  by reading the changes after the revision it holds, so before the old
  rows go, a whole-graph mark is written at the newest revision pruned: a
  graph older than that reloads, never patches from a partial list;
* agent jobs finished more than ``agent_job_retention_s`` ago;
* series points past ``series_retention_s`` (and in their rollups' windows
  already), their rollups past ``series_rollup_retention_s``, series by series;
* transfer sessions and tus uploads a day past their expiry (their slices
  and chunks go with them);
* shared rate buckets (api.rate) untouched for :data:`RATE_BUCKET_IDLE`: by
  then a bucket has refilled, so a caller without a row is as one with a
  full bucket (unless its rate is so low that a day does not pay off one
  dear request's debt);
* blobs no file and no open transfer session points at, created more than
  ``blob_grace_s`` ago, and (filesystem backend) files under the blob
  directory without a row, as old.  Each blob goes in its own transaction
  under its content's lock (storage.files.blobs.lock), which a writer of the same
  content holds from finding the blob to its commit: a blob being written
  now is never taken.

Every delete is a batch of at most ``housekeeping_batch`` rows chosen by
primary key, in its own short transaction.  :func:`counters` is what this
process has pruned since it started.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from datetime import date, datetime, timedelta
from typing import Any

from anyio import to_thread
from sqlalchemy import delete, exists, func, insert, select
from sqlalchemy.exc import IntegrityError

from storage import orm, partitions, rollups, series, values
from storage.config import Settings
from storage.db import Database
from storage.files import transfers, uploads
from storage.files.blobs import BlobStore, FilesystemBlobs, lock
from storage.runtime.leases import HOUSEKEEPING, Leases
from storage.runtime.periodic import Periodic
from storage.types import utcnow

log = logging.getLogger(__name__)

MAX_BATCHES = 200
"""Batches one kind gets in a pass; the rest waits for the next pass."""
RATE_BUCKET_IDLE = timedelta(days=1)
"""A shared rate bucket untouched this long goes (it has refilled long since)."""
ROLLUP_STEP_US = 10_000_000
"""The stretch of time one transaction of the rollups' catch-up adds at most (past the
first point after the mark): a backlog is caught up in short steps, not one long write."""
_DIGEST = re.compile(r"[0-9a-f]{64}")

_counts: dict[str, int | float] = {}
_counts_lock = threading.Lock()


def counters() -> dict[str, int | float]:
    """What this process's housekeeping removed since it started, by kind, and its passes."""
    with _counts_lock:
        return dict(_counts)


def _count(kind: str, n: int | float) -> None:
    with _counts_lock:
        _counts[kind] = _counts.get(kind, 0) + n


class Housekeeper:
    def __init__(self, database: Database, blobs: BlobStore, settings: Settings) -> None:
        self.database = database
        self.blobs = blobs
        self.settings = settings
        self.batch = settings.housekeeping_batch
        url = database.engine.url.render_as_string(hide_password=False)
        self.leases = Leases(url)
        self._passes = Periodic(settings.housekeeping_every_s, self.run_once, "housekeeping")
        self._rollups = Periodic(settings.series_rollup_every_s, self.roll_up, "rollups")

    async def start(self) -> None:
        """Make the days' partitions now, so the first values land in their own (PostgreSQL),
        then pass every ``housekeeping_every_s``."""
        await to_thread.run_sync(self.prepare)
        self._passes.start()
        self._rollups.start()

    def prepare(self, today: date | None = None) -> int:
        """The partitions of today and the days ahead, if this process holds the lease."""
        if not self.leases.healthy() or not self.leases.acquire(HOUSEKEEPING):
            return 0
        with self.database.write() as session:
            return partitions.ensure(session, today or utcnow().date())

    async def aclose(self) -> None:
        await self._rollups.aclose()
        await self._passes.aclose()
        await to_thread.run_sync(self.leases.close)

    def run_once(self, now: datetime | None = None) -> dict[str, int] | None:
        """One pass, if this process holds (or takes) the lease; what it removed, else None."""
        if not self.leases.healthy() or not self.leases.acquire(HOUSEKEEPING):
            return None
        now = now or utcnow()
        s = self.settings
        done = {
            "events": self._events(now - timedelta(seconds=s.event_retention_s)),
            "adjacency_changes": self._adjacency(now - timedelta(seconds=s.adjacency_retention_s)),
            "agent_jobs": self._agent_jobs(now - timedelta(seconds=s.agent_job_retention_s)),
            "transfer_sessions": self._by_key(
                orm.TransferSession.id,
                orm.TransferSession.expires_at < now - transfers.PURGE_AFTER,
            ),
            "uploads": self._by_key(
                orm.Upload.id, orm.Upload.expires_at < now - uploads.PURGE_AFTER
            ),
            "rate_buckets": self._by_key(  # at: the database's clock, in epoch seconds
                orm.RateBucket.key, orm.RateBucket.at < (now - RATE_BUCKET_IDLE).timestamp()
            ),
        }
        done.update(self._series(now))
        blobs, blob_bytes = self._blobs(now - timedelta(seconds=s.blob_grace_s))
        done["blobs"], done["blob_bytes"] = blobs, blob_bytes
        done["blob_files"] = self._stray_files(now - timedelta(seconds=s.blob_grace_s))
        for kind, n in done.items():
            _count(kind, n)
        _count("passes", 1)
        with _counts_lock:
            _counts["last_pass_at"] = time.time()
        if any(done.values()):
            log.info("housekeeping removed %s", {k: v for k, v in done.items() if v})
        return done

    def roll_up(self, now: datetime | None = None) -> int | None:
        """Catch the rollups up with the points up to ``series_rollup_lag_s`` before now, a
        stretch of :data:`ROLLUP_STEP_US` a transaction, if this process holds (or takes) the
        lease: how many windows were written, else None."""
        if not self.leases.healthy() or not self.leases.acquire(HOUSEKEEPING):
            return None
        now = now or utcnow()
        through = values.micros(now - timedelta(seconds=self.settings.series_rollup_lag_s))
        written = 0
        for _ in range(MAX_BATCHES):
            with self.database.write() as session:
                windows, reached = rollups.catch_up(session, through, ROLLUP_STEP_US)
            written += windows
            if reached:
                break
        _count("series_rollup_windows", written)
        return written

    # -- rows ------------------------------------------------------------------------------

    def _by_key(self, key: Any, where: Any) -> int:
        """Delete the rows ``where`` holds, ``batch`` primary keys at a time."""
        table = key.class_
        total = 0
        for _ in range(MAX_BATCHES):
            with self.database.write() as session:
                keys = list(session.scalars(select(key).where(where).limit(self.batch)))
                if keys:
                    session.execute(delete(table).where(key.in_(keys)))
            total += len(keys)
            if len(keys) < self.batch:
                break
        return total

    def _series(self, now: datetime) -> dict[str, int]:
        """Points past ``series_retention_s``, rollup windows past
        ``series_rollup_retention_s``: on PostgreSQL the days wholly past go as partitions
        (and the days ahead get theirs), then series by series, each a range of its key."""
        cut = now - timedelta(seconds=self.settings.series_retention_s)
        with self.database.write() as session:
            dropped = partitions.drop_before(session, cut.date())
            if made := partitions.ensure(session, now.date()):
                log.info("housekeeping made %d days' partitions of the series points", made)
        with self.database.read() as session:  # a point goes only once its windows hold it
            raw = min(values.micros(cut), rollups.read_mark(session) + 1)
        long = values.micros(now - timedelta(seconds=self.settings.series_rollup_retention_s))
        done = {
            "series_points": 0,
            "series_rollups": 0,
            "series_days": dropped,
        }
        after, budget = 0, MAX_BATCHES
        while budget > 0:
            with self.database.read() as session:
                found = series.all_series(session, after, self.batch)
            for number in found:
                while budget > 0:
                    budget -= 1
                    with self.database.write() as session:
                        points = series.prune_points(session, number, raw, self.batch)
                        windows = sum(
                            rollups.prune(session, number, width, long, self.batch)
                            for width in rollups.WIDTHS_US
                        )
                    done["series_points"] += points
                    done["series_rollups"] += windows
                    if points < self.batch and windows < self.batch:
                        break
            if len(found) < self.batch:
                break
            after = found[-1]
        return done

    def _events(self, before: datetime) -> int:
        return self._by_key(orm.Event.seq, orm.Event.at < before)

    def _agent_jobs(self, before: datetime) -> int:
        return self._by_key(
            orm.AgentJob.id, (orm.AgentJob.status != "running") & (orm.AgentJob.updated_at < before)
        )

    def _adjacency(self, before: datetime) -> int:
        change = orm.AdjacencyChange
        with self.database.write() as session:
            floor = session.scalar(select(func.max(change.revision)).where(change.at < before))
            if floor is None:
                return 0
            marked = session.scalar(
                select(change.pk).where(change.revision == floor, change.node_id.is_(None))
            )
            if marked is None:  # a graph that holds less than ``floor`` reloads whole
                session.execute(
                    insert(change), [{"revision": floor, "node_id": None, "at": utcnow()}]
                )
        return self._by_key(change.pk, change.revision < floor)

    # -- blobs -----------------------------------------------------------------------------

    @staticmethod
    def _unreferenced(digest: Any) -> Any:
        return ~exists().where(orm.NodeFile.sha256 == digest) & ~exists().where(
            orm.TransferSession.sha256 == digest
        )

    def _blobs(self, before: datetime) -> tuple[int, int]:
        """Collect old blobs nothing points at: each under its lock, checked again there."""
        blob = orm.Blob
        candidates = (
            select(blob.sha256)
            .where(blob.created_at < before, self._unreferenced(blob.sha256))
            .limit(self.batch)
        )
        taken = taken_bytes = 0
        for _ in range(MAX_BATCHES):
            with self.database.read() as session:
                found = list(session.scalars(candidates))
            for digest in found:
                size = self._collect(digest, before)
                if size is not None:
                    taken, taken_bytes = taken + 1, taken_bytes + size
            if len(found) < self.batch:
                break
        return taken, taken_bytes

    def _collect(self, digest: str, before: datetime) -> int | None:
        """Remove one blob if, under its lock, it is still old and unreferenced; its size."""
        blob = orm.Blob
        try:
            with self.database.write() as session:
                lock(session, digest)
                size = session.scalar(
                    select(blob.size).where(
                        blob.sha256 == digest,
                        blob.created_at < before,
                        self._unreferenced(blob.sha256),
                    )
                )
                if size is None:
                    return None
                self.blobs.remove(session, digest)
                return int(size)
        except IntegrityError:  # pointed at after all: it stays
            return None

    def _stray_files(self, before: datetime) -> int:
        """Files of the blob directory without a row, as old as the grace: what a writer whose
        transaction rolled back (or that died) left."""
        if not isinstance(self.blobs, FilesystemBlobs):
            return 0
        removed = 0
        for path in self.blobs.strays(before.timestamp()):
            if not _DIGEST.fullmatch(path.name):  # a file written aside and never renamed
                path.unlink(missing_ok=True)
                removed += 1
                continue
            with self.database.write() as session:
                lock(session, path.name)
                if session.scalar(select(orm.Blob.sha256).where(orm.Blob.sha256 == path.name)):
                    continue
                path.unlink(missing_ok=True)
                removed += 1
        return removed
