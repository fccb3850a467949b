"""The chapter's experiments over HTTP: each run once per robot state and parameters.

They are deterministic (seeded, fixed-step), so a result is cached for the
process under its parameters and the revisions of the robot's nodes; a
request for one being computed waits for it rather than starting another.
They are CPU-bound, so one runs at a time; a request that would wait longer
than ``WAIT_S`` gets 503 with Retry-After instead of holding a worker
thread.  A failure is remembered for ``FAILURE_KEPT_S``, so its waiters and
retries hear it instead of each running it again; a run stopped by its
request's budget (out of time, or its client gone) is not a failure of the
experiment and is not remembered.  With a budget, its deadline bounds the
waits too, and a cancelled request stops waiting.

A caller runs them only on a robot it reaches: one it does not is answered
as a robot that is not stored (404), so no telling which robots exist.

The server computes them in a worker process of their own
(:class:`storage.runtime.processes.BudgetedWorker`): a simulation is Python from end
to end, and on one of the server's threads it would take the interpreter's
lock in turns with the event loop and slow every other request down.
Without a worker (tests, the ``lom`` command) they compute in the calling
thread.
"""

from __future__ import annotations

import statistics
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, Final

from sqlalchemy.orm import Session

from lom.access import Act, Principal, RobotRef, allows
from lom.errors import Cancelled, LomError, OutOfTime, OverBudget, Unavailable
from lom.experiments import ExperimentName, ExperimentPublic, ExperimentQuery
from lom.routing.budget import Budget
from sim_bridge import experiments
from sim_bridge.sim.run import NodeSpec
from sim_bridge.specs import no_robot, robot_specs
from storage import nodes
from storage.runtime.processes import BudgetedWorker

KEPT: Final = 16
"""Results kept per process (a learning result with its surfaces is ~200 KB)."""
WAIT_S: Final = 60.0
FAILURE_KEPT_S: Final = 30.0
POLL_S: Final = 0.1
"""How often a waiting request looks at its budget."""
STOPPED_BY_BUDGET = (Cancelled, OutOfTime, OverBudget)

Key = tuple[Any, ...]


class ExperimentRuns:
    """The process's experiments: computed in ``worker`` (None: in the calling thread)."""

    def __init__(self, worker: BudgetedWorker | None = None) -> None:
        self._worker = worker
        self._lock = threading.Lock()
        self._computing = threading.Lock()
        """Held by the one computation running."""
        self._done: OrderedDict[Key, ExperimentPublic] = OrderedDict()
        self._failed: dict[Key, tuple[float, LomError]] = {}
        self._running: dict[Key, threading.Event] = {}

    def plan(
        self,
        session: Session,
        caller: Principal,
        name: ExperimentName,
        query: ExperimentQuery,
        budget: Budget | None = None,
    ) -> tuple[Key, dict[str, Any], Compute]:
        """What to compute for ``caller`` and under which key, read in ``session`` (which may
        close after); the computation spends from ``budget``."""
        if name == "learning":  # the learning walk needs no robot: its legs are learners
            parameters: dict[str, Any] = {"seeds": query.seeds, "steps": query.steps}
            compute = self._compute(learning, (query.seeds, query.steps), budget)
            return (name, query.seeds, query.steps), parameters, compute
        if not allows(caller, Act.read, RobotRef(query.robot)):
            raise no_robot(query.robot)
        parameters = {"robot": query.robot, "seconds": query.seconds}
        specs = robot_specs(session, query.robot)  # 404 for an unknown robot
        state = tuple((m.id, m.etag) for m in nodes.site_documents(session, query.robot))
        key = (name, query.robot, query.seconds, state)
        return key, parameters, self._compute(SIMULATED[name], (specs, query.seconds), budget)

    def latest(self, caller: Principal) -> list[ExperimentPublic]:
        """The last result of each experiment this process computed, of a robot ``caller``
        reaches, most recent first: what a viewer shows before anything is asked."""
        with self._lock:
            done = list(reversed(self._done.values()))  # the latest used last
        seen: dict[str, ExperimentPublic] = {}
        for found in done:
            robot = found.parameters.get("robot")
            if robot is not None and not allows(caller, Act.read, RobotRef(robot)):
                continue
            seen.setdefault(found.name, found)
        return list(seen.values())

    def close(self) -> None:
        """Stop the worker (a computation in it ends the request with 503)."""
        if self._worker is not None:
            self._worker.close()

    def _compute(
        self, fn: Callable[..., Computed], args: tuple[Any, ...], budget: Budget | None
    ) -> Compute:
        worker = self._worker
        if worker is None:
            return lambda: fn(*args, budget=budget)
        return lambda: worker.call(fn, args, budget or Budget.unlimited())

    def get(
        self,
        name: ExperimentName,
        key: Key,
        parameters: dict[str, Any],
        compute: Compute,
        budget: Budget | None = None,
    ) -> ExperimentPublic:
        """The result under ``key``: cached, awaited, or computed here.

        ``budget`` (the one ``compute`` was planned with) bounds the waits.
        """
        if budget is not None and budget.deadline is not None:
            deadline = budget.deadline
        else:
            deadline = time.monotonic() + WAIT_S
        while True:
            with self._lock:
                if key in self._done:
                    self._done.move_to_end(key)
                    return self._done[key]
                if key in self._failed:
                    at, error = self._failed[key]
                    if time.monotonic() - at < FAILURE_KEPT_S:
                        raise error
                    del self._failed[key]
                waiting = self._running.get(key)
                if waiting is None:
                    done = self._running[key] = threading.Event()
                    break
            if not _wait(waiting.wait, deadline, budget):
                raise _busy()
        try:
            if not _wait(lambda s: self._computing.acquire(timeout=s), deadline, budget):
                raise _busy()
            try:
                started = time.perf_counter()
                try:
                    result, series = compute()
                except STOPPED_BY_BUDGET:
                    raise  # this request's limit, not the experiment's failure
                except LomError as error:
                    with self._lock:
                        self._failed[key] = (time.monotonic(), error)
                    raise
            finally:
                self._computing.release()
            found = ExperimentPublic(
                name=name,
                parameters=parameters,
                result=result,
                series=series,
                took_s=round(time.perf_counter() - started, 3),
            )
            with self._lock:
                self._done[key] = found
                while len(self._done) > KEPT:
                    self._done.popitem(last=False)
            return found
        finally:
            with self._lock:
                del self._running[key]
            done.set()


def _wait(take: Callable[[float], bool], deadline: float, budget: Budget | None) -> bool:
    """``take(timeout)`` until it succeeds or ``deadline`` passes; a budget's flag stops it."""
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return take(0)
        if take(min(left, POLL_S)):
            return True
        if budget is not None:
            budget.check()


def _busy() -> Unavailable:
    return Unavailable("another experiment is running; try again shortly")


Computed = tuple[dict[str, Any], dict[str, Any]]
Compute = Callable[[], Computed]


def gait(specs: list[NodeSpec], seconds: float, *, budget: Budget | None) -> Computed:
    """The gait experiment on ``specs`` (the robot's nodes), with each run's footfalls."""
    result, series = experiments.gait_runs(lambda: specs, seconds, budget)
    return result, {
        "footfalls": [
            {
                "profile": s.profile,
                "gait": s.gait,
                "cycle_s": round(s.cycle_s, 4),
                "chapter_cycle_s": s.chapter_cycle_s,
                "shown_s": round(s.shown_s, 4),
                "stances": {
                    leg: [[round(a, 4), round(b, 4)] for a, b in spans]
                    for leg, spans in s.stances.items()
                },
            }
            for s in series
        ]
    }


def bandwidth(specs: list[NodeSpec], seconds: float, *, budget: Budget | None) -> Computed:
    """The bandwidth experiment on ``specs``, with each window's utilisation as its series."""
    result, series = experiments.bandwidth_runs(lambda: specs, seconds, budget)
    return result, {
        "bandwidth": [
            {
                "controller": s.controller,
                "gait": s.gait,
                "t": s.window_start_s,
                "utilisation_pct": [round(u, 4) for u in s.utilisation_pct],
            }
            for s in series
        ]
    }


def learning(seeds: int, steps: int, *, budget: Budget | None) -> Computed:
    """The learning walk: each step's mean and spread over the seeds, and the surfaces."""
    result, series = experiments.learning(seeds, steps, budget=budget)
    by_step = list(zip(*series.step_s, strict=True))
    return result, {
        "mean_step_s": [round(statistics.fmean(s), 4) for s in by_step],
        "spread_step_s": [round(statistics.pstdev(s), 4) for s in by_step],
        "surfaces": {str(step): phases for step, phases in series.surfaces.items()},
    }


SIMULATED: Final[dict[ExperimentName, Callable[..., Computed]]] = {
    "gait": gait,
    "bandwidth": bandwidth,
}
"""The experiments run on a stored robot, by name (learning needs none)."""
