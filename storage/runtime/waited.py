"""Calls on a worker thread that a cancelled task still waits for.

``anyio.to_thread.run_sync`` in a task that is cancelled the asyncio way
(``task.cancel()``, as every background loop here is stopped) returns at
once and leaves its thread running.  A thread that holds a database
connection then gives it back after its owner has closed: the engine was
disposed of meanwhile, the connection goes to a pool nobody uses any more,
and it is never closed.  :func:`run_to_end` waits for the thread before the
cancellation goes on, so whoever awaits a cancelled task knows its work is
over.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import TypeVar, TypeVarTuple, Unpack

from anyio import to_thread

T = TypeVar("T")
Args = TypeVarTuple("Args")


async def run_to_end(func: Callable[[Unpack[Args]], T], *args: *Args) -> T:
    """``func(*args)`` on a worker thread; if the caller is cancelled meanwhile, the
    cancellation is raised once the call has ended (its result, or error, is dropped)."""
    call = asyncio.ensure_future(to_thread.run_sync(func, *args))
    try:
        return await asyncio.shield(call)
    except asyncio.CancelledError:
        await asyncio.wait({call})
        if not call.cancelled():
            call.exception()  # retrieved: an error of a call nobody waits for is not logged
        raise
