"""SQLite's write-ahead log copied into the database in the background, not by a commit.

In WAL mode a commit appends to the log, and the commit that takes the log
past ``wal_autocheckpoint`` pages copies it into the database and syncs both
files: every thousandth page or so, one writer pays for all the others, and a
batch of values waits tens of milliseconds on the disk.  A server instead
checkpoints every ``LOM_SQLITE_CHECKPOINT_S`` on a worker thread, in a turn
of this process's writers (storage.db.WriteGate) so that none appends while
it copies: the copy completes, and the next writer starts the log again from
its beginning.  Pages that a second's batches wrote again and again (a node's
row, an index's leaves) are copied once, not once a commit; readers go on
(a *passive* checkpoint waits for nobody), and sqlite3 lets go of the GIL
while it works.  The commit's own checkpoint stays as a backstop
(storage.db.WAL_BACKSTOP_PAGES).
"""

from __future__ import annotations

import sqlite3
from contextlib import nullcontext

from lom.errors import Unavailable
from storage.db import Database
from storage.runtime.periodic import Periodic

PASSIVE = "PRAGMA wal_checkpoint(PASSIVE)"
"""Copy what can be copied now; never wait (the database's own statement, not the schema's)."""


class Checkpointer:
    def __init__(self, database: Database, every_s: float) -> None:
        self.database = database
        self.passes = 0
        """Checkpoints run since the process started."""
        self.pages = 0
        """Pages copied into the database by them."""
        self._last = (0, 0)
        """The log's frames, and those copied, as the last pass found them."""
        self._passes = Periodic(every_s, self.run_once, "the SQLite checkpoint")

    async def start(self) -> None:
        self._passes.start()

    async def aclose(self) -> None:
        await self._passes.aclose()

    def run_once(self) -> int:
        """One passive checkpoint: the pages it copied (none while another process's runs:
        SQLite answers busy rather than wait, and nothing new is copied)."""
        gate = self.database.gate
        # a connection first, then the writers' turn: holding the turn while waiting for
        # the pool would stall every writer behind connections that wait for the turn
        with self.database.engine.connect() as connection:
            # the driver's own connection, in no transaction (SQLAlchemy's would begin
            # one, and a reader's snapshot holds back the copy)
            driver = connection.connection.driver_connection
            assert driver is not None
            with gate.held(self.database.write_queue_s) if gate else nullcontext():
                try:
                    found = driver.execute(PASSIVE).fetchone()
                except sqlite3.OperationalError as exc:  # the driver's own, not SQLAlchemy's
                    raise Unavailable(f"the checkpoint could not run: {exc}") from exc
        _busy, frames, backfilled = (max(int(n), 0) for n in found)
        # SQLite tells how much of the log is copied in all: new since the last pass,
        # unless the log has started again meanwhile (it is shorter, or copied less)
        last_frames, last_backfilled = self._last
        again = frames < last_frames or backfilled < last_backfilled
        copied = backfilled if again else backfilled - last_backfilled
        self._last = (frames, backfilled)
        self.passes += 1
        self.pages += copied
        return copied
