"""Where a psycopg connection that was never closed had been opened.

psycopg warns when a connection it did not close is collected, and the
suite turns that warning into an error.  The collection may come long after
the leak, in an unrelated test, and the warning names only the object, so
its origin would be lost.  Each connection here remembers the test and the
stack that opened it, and the warning carries both.  A stack costs a few tens of
microseconds, and the suite opens a few thousand connections.
"""

from __future__ import annotations

import os
import traceback
import warnings
from typing import Any

import psycopg

FRAMES = 40
"""Frames kept of the stack that opened a connection: through a pool, enough to reach ours."""


def remember_origins() -> None:
    for cls in (psycopg.Connection, psycopg.AsyncConnection):
        _remember(cls)


def _remember(cls: Any) -> None:
    opened = cls.__init__

    def remembering(self: Any, *args: Any, **kwargs: Any) -> None:
        opened(self, *args, **kwargs)
        test = os.environ.get("PYTEST_CURRENT_TEST", "no test")  # pytest's: the test and phase
        stack = "".join(traceback.format_stack(limit=FRAMES)[:-1])
        self.lom_opened_at = f"during {test}, by\n{stack}"

    def reporting(self: Any) -> None:
        # psycopg's own test, with the origin added: a connection whose opening failed,
        # one closed, and one a pool holds are not leaks
        if not hasattr(self, "pgconn") or self.closed or hasattr(self, "_pool"):
            return
        origin = getattr(self, "lom_opened_at", "(not known)\n")
        warnings.warn(
            f"{object.__repr__(self)} was deleted while still open; it was opened at:\n{origin}",
            ResourceWarning,
            stacklevel=1,
        )

    cls.__init__ = remembering
    cls.__del__ = reporting
