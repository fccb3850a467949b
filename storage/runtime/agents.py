"""Agent jobs: each agent walks in a worker process, reading one node per visit, its row the record.

An agent's walk is Python from end to end (a few statements a visit), so on
a thread of the server it would hold the interpreter's lock in turns with the
event loop and slow every other request down (``bench/abuse.py``: ``/health``
p99 7-9x its idle figure under eight agent clients).  So the server walks
agents in ``processes`` worker processes (:class:`storage.runtime.processes.BudgetedWorker`:
fresh interpreters below the server's priority, each with its own
connections to the database), a thread of the server waiting on each; more
wait their turn, their rows "running".  Tests and the ``lom`` command walk
them in the calling thread instead.

The job's row holds its status, visits so far and trace, so any process
answers ``GET /agents/{id}``; the worker that walks the job writes it.
Progress is written every ``PROGRESS_EVERY`` visits, in its own short
transaction, so a long search never holds one open.  Workers end with the
server: killed at its shutdown (each agent then ends failed, saying why), or
within a second of its death.
"""

from __future__ import annotations

import logging
import queue
import secrets
import threading
from collections.abc import Callable
from typing import Final

from sqlalchemy import insert, select, update
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from lom import agents
from lom.access import Principal, Reach
from lom.adjacency import EDGE_KINDS
from lom.agents import AgentPublic, AgentTask, Exit, NodeView, Outcome
from lom.errors import Invalid, LomError, NotFound, Unavailable
from lom.routing.budget import UNLIMITED, Budget
from storage import orm
from storage.config import Settings
from storage.db import Database
from storage.files.transfers import require_opener
from storage.nodes import reaches
from storage.runtime.processes import BudgetedWorker
from storage.runtime.threads import costly_pool
from storage.types import utcnow

PROGRESS_EVERY: Final = 500
"""Visits between two progress writes."""
JOB_ID_BYTES: Final = 16
"""128 random bits: a job sent without a token is read by whoever holds its id."""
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
        self._closing = threading.Event()
        self._threads = costly_pool(processes, "agent") if settings is not None else None
        self._idle: queue.SimpleQueue[BudgetedWorker] = queue.SimpleQueue()
        self._workers = [BudgetedWorker("agents") for _ in range(processes if settings else 0)]
        for worker in self._workers:
            self._idle.put(worker)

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
        walk = (job_id, task, budget, reach)
        if self._threads is None:
            Walker(self._database).run(*walk, clock=_clock(seconds))
            done.set()
            return
        try:
            self._threads.submit(self._walk_there, walk, seconds, done)
        except RuntimeError:  # shut down meanwhile
            self._failed(job_id, STOPPED)
            done.set()

    def close(self) -> None:
        """Stop: each agent, walking or waiting, ends failed, and says so."""
        self._closing.set()
        for worker in self._workers:
            worker.close()  # a walk in it ends at once
        if self._threads is not None:
            self._threads.shutdown(wait=True)  # those waiting see the closing and say so

    def _walk_there(
        self,
        walk: tuple[str, AgentTask, int, Reach | None],
        seconds: float | None,
        done: threading.Event,
    ) -> None:
        """One job, on one of the pool's threads, walked by the worker process it takes."""
        job_id = walk[0]
        worker = self._idle.get()  # as many threads as workers: one is always idle
        try:
            if self._closing.is_set():
                raise Unavailable("the server is stopping")
            worker.call(_walk, (self._settings, *walk), _clock(seconds))
        except LomError as exc:  # the worker died, was stopped, or did not stop in time
            if not self._closing.is_set():
                log.error("agent %s: %s", job_id, exc)
            self._failed(job_id, STOPPED if self._closing.is_set() else f"the agent failed: {exc}")
        except Exception:
            log.exception("agent %s", job_id)
            self._failed(job_id, "the agent failed: a bug in the server (logged)")
        finally:
            self._idle.put(worker)
            done.set()

    def _failed(self, job_id: str, message: str) -> None:
        try:
            Walker(self._database).finish(
                job_id, Outcome("failed", 0, [], message=message), only_running=True
            )
        except SQLAlchemyError as exc:
            log.error("agent %s: its outcome was not recorded: %s", job_id, exc)


def _clock(seconds: float | None) -> Budget:
    """An agent's wall-time allowance (its visits are counted by the walk itself)."""
    return Budget(
        UNLIMITED, seconds, kind="agent", time_setting="LOM_AGENT_MAX_SECONDS", lower=("budget",)
    )


class Walker:
    """Walks agents through ``database``, in whichever process holds it."""

    def __init__(self, database: Database) -> None:
        self._database = database

    def run(
        self, job_id: str, task: AgentTask, budget: int, reach: Reach | None, *, clock: Budget
    ) -> None:
        """Walk the job, ``budget`` visits at most, until ``clock`` stops it; write the outcome."""

        def read(node_id: str) -> NodeView | None:
            return self._read(node_id, reach)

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
            except (SQLAlchemyError, LomError) as exc:  # the store failed it: say so, not hang
                log.warning("agent %s failed: %s", job_id, exc)
                outcome = Outcome("failed", 0, [], message=f"the agent could not read on: {exc}")
            self.finish(job_id, outcome)
        except SQLAlchemyError as exc:  # not even the outcome could be written
            log.error("agent %s: its outcome was not recorded: %s", job_id, exc)

    def _read(self, node_id: str, reach: Reach | None) -> NodeView | None:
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


# ---------------------------------------------------------------------- in a worker process

_databases: dict[str, Database] = {}
"""The worker's database, opened at its first walk and kept (by URL)."""


def _walk(
    settings: Settings,
    job_id: str,
    task: AgentTask,
    visits: int,
    reach: Reach | None,
    *,
    budget: Budget,
) -> None:
    """One job walked in this worker, its clock ``budget`` (the server's, shared)."""
    database = _databases.get(settings.database_url)
    if database is None:
        database = _databases[settings.database_url] = Database.open(settings)
    Walker(database).run(job_id, task, visits, reach, clock=budget)
