"""Agent jobs: each agent runs on a worker thread, reading one node per visit, its row the record.

The job's row holds its status, visits so far and trace, so any process
answers ``GET /agents/{id}``; the process that took the job runs it.
Progress is written every ``PROGRESS_EVERY`` visits, in its own short
transaction, so a long search never holds one open.
"""

from __future__ import annotations

import logging
import secrets
import threading
from collections.abc import Callable
from typing import Final

from sqlalchemy import insert, select, update
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from lom import agents
from lom.adjacency import EDGE_KINDS
from lom.agents import AgentPublic, AgentTask, Exit, NodeView, Outcome
from lom.errors import Invalid, LomError, NotFound
from storage import orm
from storage.db import Database
from storage.types import utcnow

PROGRESS_EVERY: Final = 500
"""Visits between two progress writes."""
log = logging.getLogger(__name__)


_WAY = (orm.Edge.difficulty, orm.Edge.kind, orm.Edge.step_free, orm.Edge.label)


def view(session: Session, node_id: str) -> NodeView | None:
    """What an agent learns at ``node_id``: its exits, features and tags (None: no such node)."""
    node = session.execute(
        select(orm.Node.pk, orm.Node.name, orm.Node.floor, orm.Node.in_service).where(
            orm.Node.id == node_id
        )
    ).one_or_none()
    if node is None:
        return None
    exits = [
        Exit(dst, float(w), kind, bool(sf), label, node_id, reversed=False)
        for dst, w, kind, sf, label in session.execute(
            select(
                orm.Edge.dst_id,
                orm.Edge.difficulty,
                orm.Edge.kind,
                orm.Edge.step_free,
                orm.Edge.label,
            )
            .where(orm.Edge.src_pk == node.pk)
            .order_by(orm.Edge.position)
        )
    ]
    # a neighbour's two-way edge towards this node is a way back to that neighbour
    exits += [
        Exit(owner, float(w), kind, bool(sf), label, owner, reversed=True)
        for owner, w, kind, sf, label in session.execute(
            select(
                orm.Node.id, orm.Edge.difficulty, orm.Edge.kind, orm.Edge.step_free, orm.Edge.label
            )
            .join(orm.Node, orm.Node.pk == orm.Edge.src_pk)
            .where(orm.Edge.dst_id == node_id, orm.Edge.direction == "both")
            .order_by(orm.Node.id, orm.Edge.position)
        )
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


def get(session: Session, job_id: str) -> AgentPublic:
    row = session.get(orm.AgentJob, job_id)
    if row is None:
        raise NotFound(f"no agent {job_id!r}", loc=("id",))
    return AgentPublic.model_validate(row, from_attributes=True)


class AgentJobs:
    """Starts agents and keeps their rows; ``threaded=False`` runs each in the caller (tests)."""

    def __init__(self, database: Database, *, max_budget: int, threaded: bool = True) -> None:
        self._database = database
        self._max_budget = max_budget
        self._threaded = threaded
        self._done: dict[str, threading.Event] = {}
        self._threads: list[threading.Thread] = []
        self._closed = threading.Event()

    def submit(
        self, session: Session, task: AgentTask, *, token_id: str | None = None
    ) -> tuple[str, threading.Event]:
        """Check and record the task in ``session``'s transaction; run it once that commits.

        Returns the job id and an event set when the agent stops.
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
        if unknown:
            present = set(session.scalars(select(orm.Edge.kind).where(orm.Edge.kind.in_(unknown))))
            if missing := [k for k in unknown if k not in present]:
                raise Invalid(f"unknown edge kind {missing[0]!r}", loc=("avoid",))
        job_id = secrets.token_hex(16)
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
                    "token_id": token_id,
                }
            ],
        )
        done = threading.Event()
        self._done[job_id] = done
        return job_id, done

    def start(self, job_id: str, task: AgentTask, budget: int) -> None:
        """Run the recorded job (after its row committed)."""
        done = self._done.pop(job_id, threading.Event())
        if not self._threaded:
            self._run(job_id, task, budget, done)
            return
        worker = threading.Thread(
            target=self._run, args=(job_id, task, budget, done), name=f"agent-{job_id[:8]}"
        )
        self._threads = [t for t in self._threads if t.is_alive()] + [worker]
        worker.start()

    def close(self) -> None:
        self._closed.set()
        for worker in self._threads:
            worker.join(timeout=30)

    def _run(self, job_id: str, task: AgentTask, budget: int, done: threading.Event) -> None:
        try:
            try:
                outcome = agents.run(
                    task, budget, self._read, progress=self._progress(job_id), every=PROGRESS_EVERY
                )
            except _Stopped:
                outcome = Outcome("failed", 0, [], message="the server stopped the agent")
            except (SQLAlchemyError, LomError) as exc:  # the store failed it: say so, not hang
                log.warning("agent %s failed: %s", job_id, exc)
                outcome = Outcome("failed", 0, [], message=f"the agent could not read on: {exc}")
            self._write(job_id, outcome)
        except SQLAlchemyError as exc:  # not even the outcome could be written
            log.error("agent %s: its outcome was not recorded: %s", job_id, exc)
        finally:
            done.set()

    def _read(self, node_id: str) -> NodeView | None:
        if self._closed.is_set():
            raise _Stopped
        with self._database.read() as session:
            return view(session, node_id)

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

    def _write(self, job_id: str, outcome: Outcome) -> None:
        with self._database.write() as session:
            session.execute(
                update(orm.AgentJob)
                .where(orm.AgentJob.id == job_id)
                .values(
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
