"""Threads for costly work, below the event loop's priority.

When such a thread and the event loop's thread both want a core, Linux gives
it to the loop first, so ``/health`` and plain requests keep answering while
searches and agents compute (``bench/abuse.py`` measures it).
"""

from __future__ import annotations

import contextlib
import os
import threading
from concurrent.futures import ThreadPoolExecutor

NICE = 10
"""How much lower than the event loop's thread the costly work's threads run (Linux nice)."""


def lower_priority() -> None:
    """Run the calling thread at ``NICE`` (not Linux, or not allowed: as before, no harm)."""
    with contextlib.suppress(OSError, AttributeError):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), NICE)


def lowest_priority() -> None:
    """Run the calling thread only when a core would otherwise idle (Linux ``SCHED_IDLE``).

    For worker processes: a thread of the server that wakes takes its core at
    once.  Never for the server's own threads, which share its interpreter's
    lock: one of them starved while holding it would hold up the event loop.
    Not Linux, or not allowed: :func:`lower_priority` instead.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (OSError, AttributeError):
        lower_priority()


def costly_pool(threads: int, name: str) -> ThreadPoolExecutor:
    """``threads`` threads named after ``name``, each at the lower priority."""
    return ThreadPoolExecutor(threads, thread_name_prefix=name, initializer=lower_priority)
