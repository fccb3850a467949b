"""Mesh loading in worker processes that cannot pass a memory bound.

A mesh's cost is counted before it is read (:mod:`models3d.cost`), but a
loader may still allocate more than the counts suggest.  So every read
runs in a small pool of worker processes (fresh interpreters running this
module, trimesh imported once in each; never forks of the server) whose
address space is limited with ``RLIMIT_AS``: an allocation past it fails
there, never in the server.  A call that runs past its seconds has its
worker killed; a worker that dies is replaced at the next call.  The
server only ever holds the bytes sent and the small answer.

Workers end with the server: at exit (atexit), when their pipe closes, or
within a second of the server's death (they watch their parent's pid).
"""

from __future__ import annotations

import atexit
import contextlib
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any, Final

from lom.errors import Invalid, Issue, LimitExceeded, LomError, Unavailable

WORKERS: Final = 2
"""Workers per memory bound: mesh reads are rare and each may use a lot of memory."""
_START_SECONDS: Final = 60.0
"""A worker's start (an interpreter importing numpy and trimesh) may take this long."""


class _Worker:
    """One worker process (``python -m models3d.loader``) and the parent's end of its socket."""

    def __init__(self, memory_bytes: int) -> None:
        mine, theirs = socket.socketpair()
        try:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "models3d.loader", str(theirs.fileno()), str(memory_bytes)],
                pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL,
                close_fds=True,
            )
        except OSError as exc:
            mine.close()
            raise Unavailable(f"a mesh loader could not be started: {exc}") from exc
        finally:
            theirs.close()
        self.conn = Connection(mine.detach())
        try:
            ready = self.conn.poll(_START_SECONDS) and self.conn.recv() == "ready"
        except (EOFError, OSError):
            ready = False
        if not ready:
            self.kill()
            raise Unavailable("a mesh loader did not start; try again")

    def call(self, fn: Callable[..., Any], args: tuple[Any, ...], seconds: float) -> Any:
        self.conn.send((fn, args))
        if not self.conn.poll(seconds):
            self.kill()
            raise LimitExceeded(
                f"reading the mesh took longer than {seconds:g} s (LOM_MESH_LOAD_SECONDS); "
                "simplify it, or raise LOM_MESH_LOAD_SECONDS",
                loc=("body",),
                extra={"setting": "LOM_MESH_LOAD_SECONDS", "limit": seconds},
            )
        try:
            kind, *answer = self.conn.recv()
        except (EOFError, OSError):
            self.kill()
            raise Invalid(
                "the mesh loader died reading the file: it needs more memory than "
                "LOM_MESH_LOAD_MEMORY_BYTES allows, or the file is broken",
                loc=("body",),
                extra={"setting": "LOM_MESH_LOAD_MEMORY_BYTES"},
            ) from None
        if kind == "ok":
            return answer[0]
        if kind == "memory":
            self.kill()  # a process that ran out of memory may be left half-done
            raise LimitExceeded(
                "reading the mesh needs more memory than LOM_MESH_LOAD_MEMORY_BYTES "
                f"({answer[0]} bytes); simplify it, or raise LOM_MESH_LOAD_MEMORY_BYTES",
                loc=("body",),
                extra={"setting": "LOM_MESH_LOAD_MEMORY_BYTES", "limit": answer[0]},
            )
        cls, message, issues, extra = answer
        raise cls(message, issues=issues, extra=extra)

    @property
    def alive(self) -> bool:
        return self.process.poll() is None and not self.conn.closed

    def kill(self) -> None:
        with contextlib.suppress(OSError):
            self.conn.close()
        if self.process.poll() is None:
            self.process.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(5)


class Pool:
    """Up to :data:`WORKERS` workers with one memory bound, started when first needed."""

    def __init__(self, memory_bytes: int, workers: int = WORKERS) -> None:
        self.memory_bytes = memory_bytes
        self.idle: queue.LifoQueue[_Worker | None] = queue.LifoQueue()
        for _ in range(workers):
            self.idle.put(None)  # a slot whose worker is not started yet
        self.all: set[_Worker] = set()
        self.lock = threading.Lock()
        self.closed = False

    def run(self, fn: Callable[..., Any], args: tuple[Any, ...], seconds: float) -> Any:
        """``fn(*args)`` in a worker within ``seconds``; its :class:`LomError` raised here."""
        try:
            worker = self.idle.get(timeout=seconds)
        except queue.Empty:
            raise Unavailable(
                "every mesh loader is busy; try again shortly", extra={"retry_after": 1}
            ) from None
        try:
            if self.closed:
                raise Unavailable("the server is shutting down")
            if worker is None or not worker.alive:
                worker = _Worker(self.memory_bytes)
                with self.lock:
                    self.all.add(worker)
            return worker.call(fn, args, seconds)
        finally:
            if worker is not None and not worker.alive:
                with self.lock:
                    self.all.discard(worker)
                worker = None
            self.idle.put(worker)

    def close(self) -> None:
        self.closed = True
        with self.lock:
            workers, self.all = list(self.all), set()
        for worker in workers:
            worker.kill()


_pools: dict[int, Pool] = {}
_pools_lock = threading.Lock()


def run(fn: Callable[..., Any], args: tuple[Any, ...], memory_bytes: int, seconds: float) -> Any:
    """``fn(*args)`` in a worker whose address space is at most ``memory_bytes``.

    ``fn`` must be a module-level function (it is pickled by name).  Raises
    :class:`LimitExceeded` past the time or memory, :class:`Invalid` when the
    worker dies, :class:`Unavailable` when no worker can be had.
    """
    with _pools_lock:
        pool = _pools.get(memory_bytes)
        if pool is None or pool.closed:
            pool = _pools[memory_bytes] = Pool(memory_bytes)
    return pool.run(fn, args, seconds)


def workers() -> list[int]:
    """Process ids of the running workers (for tests and ``lom status``)."""
    with _pools_lock:
        pools = list(_pools.values())
    return [w.process.pid for p in pools for w in list(p.all)]


@atexit.register
def shutdown() -> None:
    """Stop every worker (run at exit; a caller may run it sooner, the next read restarts)."""
    with _pools_lock:
        pools = list(_pools.values())
        _pools.clear()
    for pool in pools:
        pool.close()


def _serve(conn: Connection, memory_bytes: int) -> None:  # pragma: no cover - in the worker
    """The worker's loop: import, limit the address space, then answer calls until EOF."""
    _die_with_parent()
    for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"
    import resource

    import trimesh  # noqa: F401  (imported once, before the bound)

    import models3d.validate  # noqa: F401

    resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
    conn.send("ready")
    while True:
        try:
            fn, args = conn.recv()
        except (EOFError, OSError):
            return
        try:
            reply: tuple[Any, ...] = ("ok", fn(*args))
        except MemoryError:
            reply = ("memory", memory_bytes)
        except LomError as exc:
            reply = ("error", type(exc), exc.message, exc.issues, exc.extra)
        except Exception as exc:  # a loader's own bug on a hostile file: the file's fault
            text = f"the mesh could not be read: {type(exc).__name__}: {exc}"[:500]
            reply = ("error", Invalid, text, (Issue(("body",), text),), {})
        try:
            conn.send(reply)
        except MemoryError:
            conn.send(("memory", memory_bytes))
        if reply[0] == "memory":
            return


def _die_with_parent() -> None:  # pragma: no cover - in the worker
    """End this process within a second of its parent's end, even in the middle of a call."""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


if __name__ == "__main__":  # pragma: no cover - a worker: python -m models3d.loader FD BYTES
    _serve(Connection(int(sys.argv[1])), int(sys.argv[2]))
