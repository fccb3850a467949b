"""Documents rendered again after their values moved, in the background, a few at a time.

An ingest of values leaves the cached node documents behind (storage.values);
reads stay right by laying the current values over them, which costs a
parse and a render a read.  Every ``document_refresh_s`` each process
renders up to ``document_refresh_batch`` of them again and stores them, in
short transactions of their own, until none is behind: a node reporting
every second is rendered about once a refresh, not once a value.  Processes
skip the rows another holds (PostgreSQL), so several refresh side by side.
"""

from __future__ import annotations

from storage import values
from storage.db import Database
from storage.runtime.periodic import Periodic

MAX_ROUNDS = 50
"""Batches one pass renders at most: a flood of values waits for the next pass."""


class Refresher:
    def __init__(self, database: Database, every_s: float, batch: int) -> None:
        self.database = database
        self.every_s = every_s
        self.batch = batch
        self.rendered = 0
        """Documents rendered again since the process started."""
        self._passes = Periodic(every_s, self.run_once, "the document refresh")

    async def start(self) -> None:
        self._passes.start()

    async def aclose(self) -> None:
        await self._passes.aclose()

    def run_once(self) -> int:
        """Render documents behind their values until none is, or :data:`MAX_ROUNDS`; how
        many were."""
        done = 0
        for _ in range(MAX_ROUNDS):
            with self.database.write() as session:
                rendered = values.refresh(session, self.batch)
            done += rendered
            if rendered < self.batch:
                break
        self.rendered += done
        return done
