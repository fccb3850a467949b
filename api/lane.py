"""The expensive lane: costly work (route searches, experiments) on few threads of its own.

A request that may cost seconds of CPU waits here for one of
``LOM_EXPENSIVE_THREADS`` turns (experiments: one) and runs on the lane's
own threads, not on the worker threads every plain request and ``/health``
need, so a crowd of heavy requests queues up behind each other and nothing
else.  The lane's threads run at a lower priority (``storage.runtime.threads.NICE``), so when they
and the event loop both want a core, the event loop gets it.  The wait is part
of the request's wall-time budget: one that waits past its deadline ends
with the budget's 503 without having run.

While the work runs, the client's connection is watched (the ASGI
``http.disconnect`` message): when it goes away the budget's stop flag is
set, and the work stops at its next check.  Afterwards the work done is
left for the rate limiter as ``request.state.cost``, in plain requests
(``lom.routing.budget.PER_REQUEST`` gives the units of one).
"""

from __future__ import annotations

import asyncio
import contextvars
import threading
import time
import weakref
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Literal, TypeVar

import anyio
from fastapi import Request

from api.deps import services_of
from lom.routing.budget import Budget
from storage.runtime.threads import costly_pool

T = TypeVar("T")

LaneName = Literal["searches", "experiments"]
EXPERIMENT_TURNS = 1
"""Experiments compute one at a time anyway (sim_bridge.experiment_runs): more would only wait."""


class Lane:
    """The lane's turns: how many of its requests may run at once (on this event loop)."""

    def __init__(self, threads: int) -> None:
        self.turns = anyio.CapacityLimiter(threads)


_POOLS: dict[tuple[str, int], ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def _pool_of(name: LaneName, threads: int) -> ThreadPoolExecutor:
    """The process's threads for that lane, at a lower priority (made on first use)."""
    with _POOLS_LOCK:
        pool = _POOLS.get((name, threads))
        if pool is None:
            pool = _POOLS[(name, threads)] = costly_pool(threads, f"lane-{name}")
        return pool


def lane_of(request: Request, name: LaneName) -> Lane:
    """The app's lane of that name for the running event loop, made on first use.

    A limiter belongs to the loop it waits on; tests run an app on many loops.
    """
    by_loop: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, dict[str, Lane]] | None
    by_loop = getattr(request.app.state, "expensive_lanes", None)
    if by_loop is None:
        by_loop = request.app.state.expensive_lanes = weakref.WeakKeyDictionary()
    lanes = by_loop.setdefault(asyncio.get_running_loop(), {})
    lane = lanes.get(name)
    if lane is None:
        lane = lanes[name] = Lane(_turns(request, name))
    return lane


def _turns(request: Request, name: LaneName) -> int:
    threads = services_of(request.app).settings.expensive_threads
    return threads if name == "searches" else EXPERIMENT_TURNS


async def run_costly(
    request: Request, budget: Budget, work: Callable[[], T], lane_name: LaneName = "searches"
) -> T:
    """``work()`` in the lane, under ``budget``: stopped when the client leaves or time is up.

    ``work`` must spend from ``budget`` (its checks are where it stops).
    Sets ``request.state.cost`` whether it succeeds or not.  Experiments
    have a lane of their own, so a queue of them never holds up searches.
    """
    lane = lane_of(request, lane_name)
    pool = _pool_of(lane_name, _turns(request, lane_name))
    outcome: list[T] = []
    failed: list[BaseException] = []
    try:
        async with anyio.create_task_group() as group:
            waiting = anyio.CancelScope()
            group.start_soon(_watch, request, budget, waiting)
            try:
                outcome.append(await _run(lane, pool, budget, work, waiting))
            except Exception as exc:  # raised after the group, not wrapped in an ExceptionGroup
                failed.append(exc)
            group.cancel_scope.cancel()  # the watcher: the work is over
    finally:
        request.state.cost = budget.cost
    if failed:
        raise failed[0]
    return outcome[0]


async def _run(
    lane: Lane,
    pool: ThreadPoolExecutor,
    budget: Budget,
    work: Callable[[], T],
    waiting: anyio.CancelScope,
) -> T:
    with waiting:
        await _take_turn(lane, budget)
    if waiting.cancelled_caught:  # the client left while it waited
        budget.check()  # raises: cancelled
    try:
        context = contextvars.copy_context()
        return await asyncio.wrap_future(pool.submit(context.run, work))
    finally:
        lane.turns.release()


async def _take_turn(lane: Lane, budget: Budget) -> None:
    if budget.deadline is None:
        await lane.turns.acquire()
        return
    with anyio.move_on_after(max(0.0, budget.deadline - time.monotonic())):
        await lane.turns.acquire()
        return
    budget.time_up()
    budget.check()  # raises: out of time (or cancelled meanwhile)


async def _watch(request: Request, budget: Budget, waiting: anyio.CancelScope) -> None:
    """Set the budget's stop flag when the client disconnects (the body is read by now).

    A request still waiting for its turn stops waiting too.
    """
    while True:
        message = await request.receive()
        if message["type"] == "http.disconnect":
            budget.cancel()
            waiting.cancel()
            return
