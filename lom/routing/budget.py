"""What one request may spend: units of work, wall seconds, and a flag that stops it early.

Work is counted in units that do not depend on the machine (a search's
node expansions and labels, an agent's node visits, an experiment's
simulated steps), so the same request is refused the same way on any
server.  Wall time and cancellation (the client went away) share one flag,
``stop``: a one-byte array that the compiled kernels read every
:data:`CHECK_EVERY` expansions, so the check costs next to nothing in the
hot loop.  A watchdog thread sets the flag at the deadline; the server sets
it when the client disconnects.

The cost a request is charged by the rate limiter is ``1 + used /
per_request``: :data:`PER_REQUEST` is the one place that says how much work
counts as one plain request, for each kind of work.
"""

from __future__ import annotations

import heapq
import threading
import time
import weakref
from collections.abc import Sequence
from typing import Final

import numpy as np
import numpy.typing as npt

from lom.errors import Cancelled, OutOfTime, OverBudget

RUNNING: Final = 0
OUT_OF_TIME: Final = 1
CANCELLED: Final = 2
CHECK_EVERY: Final = 256
"""Expansions between two reads of the stop flag inside a kernel (a power of two)."""
UNLIMITED: Final = 2**62
SEARCH_UNITS: Final = 1000
"""Units one search call costs beyond its expansions: the Python around each kernel call
(a Yen spur's bans and path take ~0.3 ms, as long as ~1000 expansions; bench/abuse.py)."""

PER_REQUEST: Final = {
    "route": 50_000,
    "agent": 50,
    "experiment": 300,
}
"""Units of work that cost as much as one plain request, by kind of work.

route: node expansions and labels of the searches, 1000 a search call (50 ms of a core or so);
agent: node visits (each a few reads of the database);
experiment: simulated ticks of 0.01 s (gait and bandwidth) or a learning walk's ticks.
"""


class Budget:
    """One request's allowance; ``spend`` raises once it is used up or the flag is set.

    ``work_setting`` and ``time_setting`` name the settings that bound it and
    ``lower`` the request's parameters that would make it cheaper: the
    problem a refused request gets names both.
    """

    def __init__(
        self,
        work: int,
        seconds: float | None,
        *,
        kind: str = "route",
        work_setting: str = "",
        time_setting: str = "",
        lower: Sequence[str] = (),
        stop: npt.NDArray[np.uint8] | None = None,
    ) -> None:
        self.work = work
        self.used = 0
        self.kind = kind
        self.seconds = seconds
        self.work_setting = work_setting
        self.time_setting = time_setting
        self.lower = tuple(lower)
        self.stop: npt.NDArray[np.uint8] = np.zeros(1, np.uint8) if stop is None else stop
        """The flag (one byte; ``stop``: one the caller gives, say in shared memory)."""
        self.started = time.monotonic()
        self.deadline = None if seconds is None else self.started + seconds
        if self.deadline is not None:
            _WATCHDOG.watch(self)

    @classmethod
    def unlimited(cls) -> Budget:
        return cls(UNLIMITED, None)

    @property
    def left(self) -> int:
        """Work that may still be done (never negative)."""
        return max(0, self.work - self.used)

    @property
    def cost(self) -> float:
        """What the work done so far costs, in plain requests."""
        return 1.0 + self.used / PER_REQUEST.get(self.kind, 1)

    def cancel(self) -> None:
        """Stop the work at its next check: the client has gone."""
        self.stop[0] = CANCELLED

    def time_up(self) -> None:
        if self.deadline is not None and self.stop[0] == RUNNING:
            self.stop[0] = OUT_OF_TIME

    def release(self) -> None:
        """The work is over: its deadline, passing later, leaves the flag alone (a flag that
        outlives the work, as a worker's shared one does, serves the next call)."""
        self.deadline = None

    def spend(self, units: int) -> None:
        """Count ``units`` of work done; raise when over the budget, out of time or cancelled."""
        self.used += int(units)
        self.check()

    def check(self) -> None:
        flag = int(self.stop[0])
        if flag == RUNNING and self.deadline is not None and time.monotonic() >= self.deadline:
            self.time_up()
            flag = int(self.stop[0])
        if flag == CANCELLED:
            raise Cancelled("the client went away; the work was stopped")
        if flag == OUT_OF_TIME:
            raise self.out_of_time()
        if self.used > self.work:
            raise self.over()

    def over(self) -> OverBudget:
        lower = " or ".join(self.lower) or "the request's size"
        return OverBudget(
            f"this request needs more than {self.work:,} units of work, the limit "
            f"{self.work_setting} sets; lower {lower}",
            issues=(),
            extra={
                "limit": self.work_setting,
                "budget": self.work,
                "used": self.used,
                "lower": list(self.lower),
            },
        )

    def out_of_time(self) -> OutOfTime:
        lower = " or ".join(self.lower) or "the request's size"
        return OutOfTime(
            f"this request did not finish within {self.seconds:g} s, the limit "
            f"{self.time_setting} sets; lower {lower}, or retry when the server is less busy",
            extra={
                "limit": self.time_setting,
                "seconds": self.seconds,
                "used": self.used,
                "lower": list(self.lower),
            },
        )


class _Watchdog:
    """One daemon thread that sets each watched budget's flag at its deadline."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, weakref.ref[Budget]]] = []
        self._order = 0
        self._wake = threading.Condition()
        self._thread: threading.Thread | None = None

    def watch(self, budget: Budget) -> None:
        assert budget.deadline is not None
        with self._wake:
            self._order += 1
            heapq.heappush(self._heap, (budget.deadline, self._order, weakref.ref(budget)))
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._run, name="budgets", daemon=True)
                self._thread.start()
            self._wake.notify()

    def _run(self) -> None:
        with self._wake:
            while True:
                now = time.monotonic()
                while self._heap and self._heap[0][0] <= now:
                    _, _, ref = heapq.heappop(self._heap)
                    if (budget := ref()) is not None:
                        budget.time_up()
                wait = self._heap[0][0] - now if self._heap else None
                self._wake.wait(wait)


_WATCHDOG = _Watchdog()
