"""Costly pure computations in a worker process of their own, under the caller's budget.

Work that is Python from end to end (an experiment's simulations) holds the
interpreter's lock while it runs; on a thread of the server it takes that
lock in turns with the event loop, and every other request waits its turn
(``bench/abuse.py``).  A :class:`BudgetedWorker` runs such a call in one
worker process (a fresh interpreter, never a fork of the server, below the
server's priority) and waits for its answer, so the server's own threads
only wait.

The caller's :class:`~lom.routing.budget.Budget` goes with the call: the
worker spends from a copy that shares its stop flag with the server (one
byte of shared memory), so the server's watchdog, or a client that leaves,
stops the work at its next check, and the work done comes back as
``budget.used``.  A call that does not stop within :data:`STOP_GRACE_S` of
being told has its worker killed; a worker that dies is started again at
the next call.  Workers end with the server: when it closes them, or within
a second of its death.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any, Final, TypeVar

import numpy as np

from lom.errors import LomError, Unavailable
from lom.routing.budget import RUNNING, Budget
from storage.runtime.threads import lowest_priority

T = TypeVar("T")

POLL_S: Final = 0.05
"""How often the server, waiting, passes its budget's flag on to the worker."""
STOP_GRACE_S: Final = 5.0
"""How long a worker told to stop may take to reach its next check before it is killed."""
START_S: Final = 60.0
"""A worker's start (an interpreter importing what the call needs) may take this long."""
PARENT_POLL_S: Final = 1.0
_CONTEXT = multiprocessing.get_context("spawn")


class BudgetedWorker:
    """One worker process, started on first use; calls take turns on it."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._lock = threading.Lock()
        self._process: BaseProcess | None = None
        self._conn: Connection | None = None
        self._stop: Any = _CONTEXT.RawArray("B", 1)  # the stop flag, shared with the worker
        self._closed = False

    def call(self, fn: Callable[..., T], args: tuple[Any, ...], budget: Budget) -> T:
        """``fn(*args, budget=...)`` in the worker, spending from ``budget``; its answer.

        ``fn`` and ``args`` must pickle (a module-level function and plain
        data).  Raises the :class:`LomError` ``fn`` raised (anything else, a
        bug, as a RuntimeError naming it), the budget's error when it is
        stopped (out of time, or its client gone), or :class:`Unavailable`
        when the worker died.
        """
        with self._lock:
            conn = self._started()
            self._stop[0] = RUNNING
            left = None if budget.deadline is None else max(0.0, budget.deadline - time.monotonic())
            try:
                conn.send((fn, args, _Allowance(budget, left)))
            except OSError as exc:  # it died since its last answer (or is being closed)
                self._kill()
                raise self._gone() from exc
            told: float | None = None
            while not conn.poll(POLL_S):
                flag = int(budget.stop[0])
                if budget.deadline is not None and time.monotonic() >= budget.deadline:
                    budget.time_up()
                    flag = int(budget.stop[0])
                if flag != RUNNING and told is None:
                    self._stop[0] = flag
                    told = time.monotonic()
                if told is not None and time.monotonic() - told > STOP_GRACE_S:
                    self._kill()
                    budget.check()  # raises: stopped
                if self._process is None or not self._process.is_alive():
                    self._kill()
                    raise self._gone()
            try:
                kind, answer, used = conn.recv()
            except (EOFError, OSError) as exc:
                self._kill()
                raise self._gone() from exc
        budget.used = used
        if kind == "error":
            raise answer
        if kind == "bug":
            raise RuntimeError(f"the {self.name} worker's computation failed: {answer}")
        return answer  # type: ignore[no-any-return]

    def close(self) -> None:
        """Kill the worker, busy or not: a call in it ends with :class:`Unavailable`."""
        self._closed = True
        process = self._process
        if process is not None:
            process.kill()  # not under the lock: a call holds it until its worker answers
        with self._lock:
            self._kill()

    def _gone(self) -> Unavailable:
        if self._closed:
            return Unavailable("the server is stopping")
        return Unavailable(f"the {self.name} worker died; try again")

    def _started(self) -> Connection:
        if self._closed:
            raise self._gone()
        if self._conn is not None and self._process is not None and self._process.is_alive():
            return self._conn
        self._kill()
        mine, theirs = _CONTEXT.Pipe()
        process = _CONTEXT.Process(
            target=_serve,
            args=(theirs, self._stop, os.getpid()),
            name=f"lom-{self.name}",
            daemon=True,
        )
        # started from a thread of its own below the server's priority, which the new
        # process inherits: even its start (an interpreter importing the work) yields
        starter = threading.Thread(target=_start_below, args=(process,), name="starter")
        starter.start()
        starter.join()
        theirs.close()
        self._process, self._conn = process, mine  # from now on, close() kills it
        try:
            ready = mine.poll(START_S) and mine.recv() == "ready"
        except (EOFError, OSError):
            ready = False
        if not ready or self._closed:
            self._kill()
            if self._closed:
                raise self._gone()
            raise Unavailable(f"the {self.name} worker did not start; try again")
        return mine

    def _kill(self) -> None:
        process, conn = self._process, self._conn
        self._process = self._conn = None
        if process is not None and process.is_alive():
            process.kill()
            process.join(timeout=5)
        if conn is not None:
            conn.close()


class _Allowance:
    """What crosses to the worker of a budget: its limits, what is used and the time left."""

    def __init__(self, budget: Budget, seconds: float | None) -> None:
        self.work = budget.work
        self.used = budget.used
        self.seconds = seconds
        self.labels = (budget.kind, budget.work_setting, budget.time_setting, budget.lower)
        self.limit = budget.seconds

    def budget(self, stop: np.ndarray[Any, np.dtype[np.uint8]]) -> Budget:
        kind, work_setting, time_setting, lower = self.labels
        copy = Budget(
            self.work,
            self.seconds,
            kind=kind,
            work_setting=work_setting,
            time_setting=time_setting,
            lower=lower,
            stop=stop,
        )
        copy.used = self.used
        copy.seconds = self.limit  # its problem names the setting's seconds, not those left
        return copy


def _start_below(process: BaseProcess) -> None:
    lowest_priority()
    process.start()


def _serve(conn: Connection, stop: Any, parent: int) -> None:
    """The worker's loop: each call's answer, or the error it raised, and the work it used."""
    lowest_priority()  # inherited already; again, should the start have been elsewhere
    threading.Thread(target=_watch_parent, args=(parent,), name="parent", daemon=True).start()
    flag = np.frombuffer(stop, dtype=np.uint8)
    conn.send("ready")
    while True:
        try:
            fn, args, allowance = conn.recv()
        except (EOFError, OSError):
            return  # the server closed its end
        budget = allowance.budget(flag)
        try:
            answer = fn(*args, budget=budget)
        except LomError as exc:
            outcome: tuple[str, Any, int] = ("error", exc, budget.used)
        except Exception as exc:  # a bug in the work: the server's 500, not the worker's end
            outcome = ("bug", repr(exc), budget.used)
        else:
            outcome = ("ok", answer, budget.used)
        # before answering: its deadline (this clock's, later than the server's) must not
        # stop the next call, which shares the flag
        budget.release()
        conn.send(outcome)


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_S)
    os._exit(1)
