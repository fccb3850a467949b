"""Work done every so often in the background, on a worker thread, until the process closes.

A pass that fails because the database is away (or busy) is logged and
tried again at the next one; anything else is a bug and ends the task.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from typing import Any

from sqlalchemy.exc import OperationalError

from lom.errors import Unavailable
from storage.runtime.waited import run_to_end

log = logging.getLogger(__name__)


class Periodic:
    """``work`` every ``every_s`` seconds, on a worker thread; ``what`` names it in the log."""

    def __init__(self, every_s: float, work: Callable[[], Any], what: str) -> None:
        self.every_s = every_s
        self.work = work
        self.what = what
        self._task: asyncio.Task[None] | None = None

    def start(self) -> None:
        if self._task is None:
            self._task = asyncio.get_running_loop().create_task(self._forever())

    async def aclose(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    async def _forever(self) -> None:
        while True:
            await asyncio.sleep(self.every_s)
            try:
                await run_to_end(self.work)
            except (OperationalError, OSError, Unavailable) as exc:
                log.warning("%s could not run: %s", self.what, exc)
