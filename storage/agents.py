"""Agent jobs: each agent walks in a worker process, reading one node per visit, its row the record.

An agent's walk is Python from end to end (a few statements a visit), so on
a thread of the server it would hold the interpreter's lock in turns with the
event loop and slow every other request down (``bench/abuse.py``: ``/health``
p99 7-9x its idle figure under eight agent clients).  So the server walks
agents in ``processes`` workers of its own (fresh interpreters, below the
server's priority, each with its own connections to the database); more
wait their turn, their rows "running".  Tests and the ``lom`` command walk
them in the calling thread instead.

The job's row holds its status, visits so far and trace, so any process
answers ``GET /agents/{id}``; the worker that walks the job writes it.
Progress is written every ``PROGRESS_EVERY`` visits, in its own short
transaction, so a long search never holds one open.  Workers end with the
server: told at its shutdown (each agent then ends failed, saying why), or
within a second of its death.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import secrets
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.synchronize import Event as ProcessEvent
from typing import Final

from sqlalchemy import insert, select, update
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from lom import agents
from lom.access import Principal, Reach
from lom.adjacency import EDGE_KINDS
from lom.agents import AgentPublic, AgentTask, Exit, NodeView, Outcome
from lom.errors import Invalid, LomError, NotFound
from lom.routing.budget import UNLIMITED, Budget
from storage import orm
from storage.config import Settings
from storage.db import Database
from storage.nodes import reaches
from storage.threads import lower_priority
from storage.transfers import require_opener
from storage.types import utcnow

PROGRESS_EVERY: Final = 500
"""Visits between two progress writes."""
JOB_ID_BYTES: Final = 16
"""128 random bits: a job sent without a token is read by whoever holds its id."""
PARENT_POLL_S: Final = 1.0
"""How often a worker looks whether the server that started it is still there."""
STOPPED: Final = "the server stopped the agent"
log = logging.getLogger(__name__)


def view(session: Session, node_id: str, reach: Reach | None = None) -> NodeView | None:
    """What an agent learns at ``node_id``: its exits, features and tags (None: no such node).

    With a ``reach`` (the limited token's that sent it), a node outside it is
    as absent, and so is every exit towards one: the agent never hears of it.
    """
    found = select(orm.Node.pk, orm.Node.name, orm.Node.floor, orm.Node.in_service).where(
        orm.Node.id == node_id
    )
    node = session.execute(found if reach is None else found.where(reaches(reach))).one_or_none()
    if node is None:
        return None
    ahead = (
        select(
            orm.Edge.dst_id, orm.Edge.difficulty, orm.Edge.kind, orm.Edge.step_free, orm.Edge.label
        )
        .where(orm.Edge.src_pk == node.pk)
        .order_by(orm.Edge.position)
    )
    if reach is not None:  # the far end must be within reach too
        ahead = ahead.join(orm.Node, orm.Node.id == orm.Edge.dst_id).where(reaches(reach))
    exits = [
        Exit(dst, float(w), kind, bool(sf), label, node_id, reversed=False)
        for dst, w, kind, sf, label in session.execute(ahead)
    ]
    # a neighbour's two-way edge towards this node is a way back to that neighbour
    back = (
        select(orm.Node.id, orm.Edge.difficulty, orm.Edge.kind, orm.Edge.step_free, orm.Edge.label)
        .join(orm.Node, orm.Node.pk == orm.Edge.src_pk)
        .where(orm.Edge.dst_id == node_id, orm.Edge.direction == "both")
        .order_by(orm.Node.id, orm.Edge.position)
    )
    if reach is not None:  # the neighbour is the edge's owner
        back = back.where(reaches(reach))
    exits += [
        Exit(owner, float(w), kind, bool(sf), label, owner, reversed=True)
        for owner, w, kind, sf, label in session.execute(back)
    ]
    features = [
        {"guid": guid, "kind": kind, "label": label, "node": node_id}
        for guid, kind, label in session.execute(
            select(orm.StaticFeature.guid, orm.StaticFeature.kind, orm.StaticFeature.label)
            .where(orm.StaticFeature.node_pk == node.pk)
            .order_by(orm.StaticFeature.position)
        )
    ]
    tags = list(session.scalars(select(orm.Tag.tag).where(orm.Tag.node_pk == node.pk)))
    return NodeView(node_id, node.name, node.floor, bool(node.in_service), exits, features, tags)


def get(session: Session, job_id: str, caller: Principal) -> AgentPublic:
    """The job, for the caller that sent it; anyone else is told, alike, that there is none.

    A job whose row names no sender (one from before jobs had owners) is
    nobody's, as a transfer session is: no caller reads it, not even one
    without a token.  ``limited_to_reach`` is the sender's: only the sender
    reads a job, and a token's reach never changes, so it is the reach the
    agent walked in.
    """
    missing = NotFound(f"no agent {job_id!r}", loc=("id",))
    row = session.get(orm.AgentJob, job_id)
    if row is None:
        raise missing
    require_opener(caller, row.token_id, missing)
    job = AgentPublic.model_validate(row, from_attributes=True)
    return job.model_copy(update={"limited_to_reach": True}) if caller.limited else job


class AgentJobs:
    """Starts agents and keeps their rows.

    With ``settings`` (the server's), agents walk in ``processes`` worker
    processes that open the database those settings name; without, each
    walks in the thread that starts it (tests, the ``lom`` command).
    """

    def __init__(
        self,
        database: Database,
        *,
        max_budget: int,
        settings: Settings | None = None,
        processes: int = 2,
    ) -> None:
        self._database = database
        self._max_budget = max_budget
        self._settings = settings
        self._processes = processes
        self._done: dict[str, threading.Event] = {}
        self._lock = threading.Lock()
        self._closed = False
        context = multiprocessing.get_context("spawn")  # never a fork of a threaded server
        self._stopping: ProcessEvent = context.Event()
        self._pool: ProcessPoolExecutor | None = None

    def submit(
        self, session: Session, task: AgentTask, *, sender: Principal
    ) -> tuple[str, threading.Event]:
        """Check and record the task in ``session``'s transaction; run it once that commits.

        The job is ``sender``'s alone: its row records the sender's
        :attr:`Principal.key`, and only that key reads it (there is no default:
        a job is never anyone's by omission).  An edge kind to avoid that is
        not a standard one must be on some edge, but not for a limited sender:
        whether an edge outside its reach has a kind is not its to learn, so
        any well-formed kind is accepted (avoiding one no edge it reaches has
        avoids nothing).  Returns the job id and an event set when the agent
        stops.
        """
        budget = task.budget or self._max_budget
        if budget > self._max_budget:
            raise Invalid(
                f"a budget of {budget} visits is over this server's limit of {self._max_budget}",
                loc=("budget",),
            )
        if session.scalar(select(orm.Node.id).where(orm.Node.id == task.start)) is None:
            raise NotFound(f"no node {task.start!r}", loc=("from",))
        if (
            task.to is not None
            and session.scalar(select(orm.Node.id).where(orm.Node.id == task.to)) is None
        ):
            raise NotFound(f"no node {task.to!r}", loc=("to",))
        unknown = sorted(set(task.avoid) - set(EDGE_KINDS))
        if unknown and not sender.limited:
            present = set(session.scalars(select(orm.Edge.kind).where(orm.Edge.kind.in_(unknown))))
            if missing := [k for k in unknown if k not in present]:
                raise Invalid(f"unknown edge kind {missing[0]!r}", loc=("avoid",))
        job_id = secrets.token_hex(JOB_ID_BYTES)
        now = utcnow()
        session.execute(
            insert(orm.AgentJob),
            [
                {
                    "id": job_id,
                    "task": task.model_dump(mode="json", by_alias=True, exclude_none=True),
                    "status": "running",
                    "budget": budget,
                    "visits": 0,
                    "result": None,
                    "message": None,
                    "trace": [],
                    "created_at": now,
                    "updated_at": now,
                    "token_id": sender.key,
                }
            ],
        )
        done = threading.Event()
        self._done[job_id] = done
        return job_id, done

    def start(
        self,
        job_id: str,
        task: AgentTask,
        budget: int,
        *,
        reach: Reach | None,
        seconds: float | None = None,
    ) -> None:
        """Run the recorded job (after its row committed), within ``reach`` (None: every node).

        ``reach`` is the sender's :attr:`Principal.reach`, never left out by default.
        The agent stops, exhausted, after ``seconds`` of wall time (None: no limit).
        """
        done = self._done.pop(job_id, threading.Event())
        if self._settings is None:
            Walker(self._database, self._stopping.is_set).run(job_id, task, budget, reach, seconds)
            done.set()
            return
        pool: ProcessPoolExecutor | None = None
        try:
            try:
                pool = self._workers()
                future = pool.submit(_walk, job_id, task, budget, reach, seconds)
            except BrokenProcessPool:  # a worker died since the last job: a fresh pool takes it
                self._discard(pool)
                pool = self._workers()
                future = pool.submit(_walk, job_id, task, budget, reach, seconds)
        except (BrokenProcessPool, RuntimeError) as exc:  # shutting down, or no worker starts
            self._ended(job_id, done, exc, pool)
            return
        future.add_done_callback(lambda f: self._ended(job_id, done, _failure(f), pool))

    def close(self) -> None:
        """Stop: each agent, running or waiting, ends failed at its next read, and says so."""
        with self._lock:
            self._closed = True
            pool, self._pool = self._pool, None
        self._stopping.set()
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)

    def _workers(self) -> ProcessPoolExecutor:
        """The pool, started on first use, and again after a worker died (the pool breaks)."""
        assert self._settings is not None
        with self._lock:
            if self._closed:
                raise RuntimeError("the server is stopping")
            if self._pool is None:
                self._pool = ProcessPoolExecutor(
                    self._processes,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_start_worker,
                    initargs=(self._settings, self._stopping, os.getpid()),
                )
            return self._pool

    def _discard(self, pool: ProcessPoolExecutor | None) -> None:
        """Forget ``pool`` (broken: a worker died) if it is still the one in use."""
        with self._lock:
            if pool is None or self._pool is not pool:
                return
            self._pool = None
        pool.shutdown(wait=False, cancel_futures=True)

    def _ended(
        self,
        job_id: str,
        done: threading.Event,
        failure: BaseException | None,
        pool: ProcessPoolExecutor | None,
    ) -> None:
        """The walk is over: when its worker could not finish it, the row says so."""
        try:
            if failure is not None:
                if isinstance(failure, BrokenProcessPool):
                    self._discard(pool)  # the next job starts a fresh pool
                stopped = self._closed or failure is _CANCELLED
                message = STOPPED if stopped else f"the agent's worker failed: {failure}"
                if not stopped:
                    log.error("agent %s: %s", job_id, failure)
                Walker(self._database, lambda: False).finish(
                    job_id, Outcome("failed", 0, [], message=message), only_running=True
                )
        except SQLAlchemyError as exc:
            log.error("agent %s: its outcome was not recorded: %s", job_id, exc)
        finally:
            done.set()


class Walker:
    """Walks agents through ``database``, in whichever process holds it; stops once
    ``stopping()`` is true (the server is shutting down)."""

    def __init__(self, database: Database, stopping: Callable[[], bool]) -> None:
        self._database = database
        self._stopping = stopping

    def run(
        self,
        job_id: str,
        task: AgentTask,
        budget: int,
        reach: Reach | None,
        seconds: float | None = None,
    ) -> None:
        def read(node_id: str) -> NodeView | None:
            return self._read(node_id, reach)

        clock = Budget(
            UNLIMITED,
            seconds,
            kind="agent",
            time_setting="LOM_AGENT_MAX_SECONDS",
            lower=("budget",),
        )
        try:
            try:
                outcome = agents.run(
                    task,
                    budget,
                    read,
                    progress=self._progress(job_id),
                    every=PROGRESS_EVERY,
                    clock=clock,
                )
            except _Stopped:
                outcome = Outcome("failed", 0, [], message=STOPPED)
            except (SQLAlchemyError, LomError) as exc:  # the store failed it: say so, not hang
                log.warning("agent %s failed: %s", job_id, exc)
                outcome = Outcome("failed", 0, [], message=f"the agent could not read on: {exc}")
            self.finish(job_id, outcome)
        except SQLAlchemyError as exc:  # not even the outcome could be written
            log.error("agent %s: its outcome was not recorded: %s", job_id, exc)

    def _read(self, node_id: str, reach: Reach | None) -> NodeView | None:
        if self._stopping():
            raise _Stopped
        with self._database.read() as session:
            return view(session, node_id, reach)

    def _progress(self, job_id: str) -> Callable[[int, list[str]], None]:
        def report(visits: int, trace: list[str]) -> None:
            # the trace is written once, at the end: rewriting it each time grows quadratically
            with self._database.write() as session:
                session.execute(
                    update(orm.AgentJob)
                    .where(orm.AgentJob.id == job_id)
                    .values(visits=visits, updated_at=utcnow())
                )

        return report

    def finish(self, job_id: str, outcome: Outcome, *, only_running: bool = False) -> None:
        """Record the job's outcome (``only_running``: unless it already has one)."""
        done = update(orm.AgentJob).where(orm.AgentJob.id == job_id)
        if only_running:
            done = done.where(orm.AgentJob.status == "running")
        with self._database.write() as session:
            session.execute(
                done.values(
                    status=outcome.status,
                    visits=outcome.visits,
                    trace=outcome.trace,
                    result=outcome.result.model_dump(mode="json") if outcome.result else None,
                    message=outcome.message,
                    updated_at=utcnow(),
                )
            )


class _Stopped(Exception):
    """The server is shutting down: the agent stops where it is."""


_CANCELLED = _Stopped("never started: the server stopped")


def _failure(future: Future[None]) -> BaseException | None:
    if future.cancelled():
        return _CANCELLED
    return future.exception()


# ---------------------------------------------------------------------- in a worker process

_walker: Walker | None = None


def _start_worker(settings: Settings, stopping: ProcessEvent, parent: int) -> None:
    """A worker's start: below the server's priority, its own database, watching its parent."""
    global _walker
    lower_priority()
    _walker = Walker(Database.open(settings), stopping.is_set)
    threading.Thread(target=_watch_parent, args=(parent,), name="parent", daemon=True).start()


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_S)
    os._exit(1)  # the server died without telling: an agent of nobody's


def _walk(
    job_id: str, task: AgentTask, budget: int, reach: Reach | None, seconds: float | None
) -> None:
    assert _walker is not None, "not in a worker started by AgentJobs"
    _walker.run(job_id, task, budget, reach, seconds)
