"""The composition root: every service a server holds, built by one function.

The app's lifespan, its fast paths, its dependencies and the tests all take
their services from :func:`build`, so each choice of backend is made here and
nowhere else: whether the event loop reads through connections of its own
(SQLite) or pools (PostgreSQL), where blobs live, and whether costly work runs
on threads and worker processes of its own or inline, in the caller's thread.
"""

from __future__ import annotations

import enum
import gc
import logging
from dataclasses import dataclass, field

from api.mqtt import Bridge
from models3d import loader
from sim_bridge.experiment_runs import ExperimentRuns
from sim_bridge.runner import Runs
from storage import events
from storage.config import Settings
from storage.db import Database
from storage.files.blobs import BlobStore, DatabaseBlobs
from storage.runtime.agents import AgentJobs
from storage.runtime.checkpointer import Checkpointer
from storage.runtime.housekeeping import Housekeeper
from storage.runtime.hub import Hub
from storage.runtime.loop.acks import Acks, AckWriter, SqliteAcks
from storage.runtime.loop.documents import (
    DocumentSource,
    PostgresDocumentReader,
    SessionDocumentReader,
    SqliteDocumentReader,
)
from storage.runtime.loop.file_reads import FileReads, FileSource, SqliteFileReads
from storage.runtime.loop.robots import SqliteSiteStore
from storage.runtime.loop.sqlite_loop import sqlite_path
from storage.runtime.processes import BudgetedWorker
from storage.runtime.refresher import Refresher
from storage.runtime.route_graph import RouteGraph
from storage.tokens import TokenBook

log = logging.getLogger(__name__)


class Wiring(enum.Enum):
    """How the services do their work."""

    SERVER = "server"
    """The event loop reads through connections or pools of its own; route searches,
    agents and experiments run on threads and worker processes; the hub, the runs'
    leadership and housekeeping run in the background once :meth:`Services.start` runs."""

    INLINE = "inline"
    """Everything in the caller's thread, through the database's own sessions, nothing in
    the background: the only way over a database whose sessions share one connection (a
    test's transaction), and what the fast paths are compared against."""


@dataclass(eq=False)
class Services:
    """What a running server holds, for the app's routes, middleware and lifespan."""

    settings: Settings
    database: Database
    wiring: Wiring
    blobs: BlobStore
    documents: DocumentSource
    file_reads: FileSource
    acks: AckWriter
    site_store: SqliteSiteStore | None
    """The event loop's reader of posed scenes (SQLite with database blobs), else None."""
    hub: Hub
    tokens: TokenBook
    runs: Runs
    experiment_runs: ExperimentRuns
    agent_jobs: AgentJobs
    housekeeper: Housekeeper | None
    refresher: Refresher | None
    """Renders documents behind their values again (a server; inline reads lay them over)."""
    checkpointer: Checkpointer | None = None
    """Copies SQLite's write-ahead log into the database in the background (a server on a
    SQLite file, ``LOM_SQLITE_CHECKPOINT_S`` above 0)."""
    route_graph: RouteGraph | None = None
    """Built once the database answers (it may load the graph)."""
    bridge: Bridge | None = None
    """The MQTT bridge, when ``LOM_MQTT_URL`` is set and its broker answered."""
    ready: bool = False
    """API requests answer 503 until :meth:`start` has finished."""
    _started: list[str] = field(default_factory=list)

    async def start(self) -> None:
        """Start what needs the database, once it answers; then serve.

        Tried again from the first step not done if the database goes meanwhile.
        """
        if self.wiring is Wiring.INLINE:  # nothing runs in the background
            self.ready = True
            return
        if "hub" not in self._started:
            await self.hub.start()
            tokens = self.tokens
            self.hub.listen(
                lambda entry: entry.topic == events.TOKENS,
                lambda entry: tokens.forget(str(entry.data.get("token_id"))),
            )
            self._started.append("hub")
        if "runs" not in self._started:
            await self.runs.start()  # its hub listeners are taken once however often
            self._started.append("runs")
        # optional: a broker away at start-up is tried again, not fatal
        settings = self.settings
        if settings.mqtt_url and self.bridge is None:
            self.bridge = Bridge(
                settings.mqtt_url,
                settings.mqtt_prefix,
                database=self.database,
                hub=self.hub,
                tokens=self.tokens,
                leases=self.runs.leadership.leases,
                settings=settings,
            )
            await self.bridge.start()
        if self.route_graph is None:
            self.route_graph = RouteGraph(
                self.database, settings.route_landmarks, preload=settings.route_preload
            )
        if self.housekeeper is not None:
            await self.housekeeper.start()
        if self.refresher is not None:
            await self.refresher.start()
        if self.checkpointer is not None:
            await self.checkpointer.start()
        self.ready = True
        # what start-up built lives as long as the process: keep it out of the
        # collector's full passes, which otherwise scan it all (tail latency)
        gc.freeze()

    async def aclose(self) -> None:
        """Stop what :meth:`start` started, then close the rest."""
        if self.checkpointer is not None:
            await self.checkpointer.aclose()
        if self.refresher is not None:
            await self.refresher.aclose()
        if self.housekeeper is not None:
            await self.housekeeper.aclose()
        if self.bridge is not None:
            await self.bridge.aclose()
        if "runs" in self._started:
            await self.runs.aclose()
        await self.hub.aclose()
        await self.documents.aclose()
        self.close()
        loader.shutdown()  # the mesh loaders' processes

    def close(self) -> None:
        """Close what holds threads, processes or connections and needs no event loop: all
        an inline wiring holds."""
        if self.route_graph is not None:
            self.route_graph.close()
        if "runs" not in self._started:  # a started runs closes its leases itself
            self.runs.leadership.close()
        self.agent_jobs.close()
        self.experiment_runs.close()
        self.acks.close()
        if self.site_store is not None:
            self.site_store.close()
        self.file_reads.close()
        self.documents.close()


def build(
    settings: Settings,
    database: Database,
    *,
    wiring: Wiring | None = None,
    blobs: BlobStore | None = None,
) -> Services:
    """Every service over ``database``; none started.

    ``wiring`` defaults to :attr:`Wiring.INLINE` for a database whose sessions
    share one connection, else :attr:`Wiring.SERVER`.  ``blobs`` replaces the
    store the settings name (tests use tiny chunks, so ranges cross rows).
    """
    if wiring is None:
        wiring = Wiring.INLINE if database.shares_one_connection else Wiring.SERVER
    blobs = blobs if blobs is not None else BlobStore.from_settings(settings)
    hub = Hub(database, poll_s=settings.event_poll_s)
    runs = Runs(database, settings, hub)
    tokens = TokenBook(database, cache_s=settings.token_cache_s)
    if wiring is Wiring.INLINE:
        runs.listen()  # calls and inputs reach it when a request syncs the hub
        return Services(
            settings=settings,
            database=database,
            wiring=wiring,
            blobs=blobs,
            documents=SessionDocumentReader(database),
            file_reads=FileReads(database, blobs),
            acks=Acks(database),
            site_store=None,
            hub=hub,
            tokens=tokens,
            runs=runs,
            experiment_runs=ExperimentRuns(),
            agent_jobs=AgentJobs(database, max_budget=settings.agent_max_budget),
            housekeeper=None,
            refresher=None,
            route_graph=RouteGraph(database, background=False),
            ready=True,
        )
    path = sqlite_path(database)
    file_reads = FileReads(database, blobs)
    site_store = None
    if path is not None and isinstance(blobs, DatabaseBlobs):  # files the loop can read
        file_reads, site_store = SqliteFileReads(database, blobs, path), SqliteSiteStore(path)
    documents: DocumentSource
    if database.postgres:
        documents = PostgresDocumentReader(database, settings.db_read_pool_size)
    elif path is not None:
        documents = SqliteDocumentReader(path)
    else:
        documents = SessionDocumentReader(database)
    return Services(
        settings=settings,
        database=database,
        wiring=wiring,
        blobs=blobs,
        documents=documents,
        file_reads=file_reads,
        acks=SqliteAcks(database, path) if path is not None else Acks(database),
        site_store=site_store,
        hub=hub,
        tokens=tokens,
        runs=runs,
        experiment_runs=ExperimentRuns(BudgetedWorker("experiments")),
        agent_jobs=AgentJobs(
            database,
            max_budget=settings.agent_max_budget,
            settings=settings,
            processes=settings.expensive_threads,
        ),
        housekeeper=Housekeeper(database, blobs, settings),
        refresher=Refresher(database, settings.document_refresh_s, settings.document_refresh_batch),
        checkpointer=(
            Checkpointer(database, settings.sqlite_checkpoint_s)
            if path is not None and settings.sqlite_checkpoint_s > 0
            else None
        ),
    )
