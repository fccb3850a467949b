"""Calls on worker threads that a cancelled task still waits for."""

from __future__ import annotations

import asyncio
import gc
import threading

import anyio
import pytest
from anyio import to_thread

from storage.runtime.waited import run_to_end

pytestmark = pytest.mark.anyio


@pytest.fixture
def anyio_backend() -> str:
    return "asyncio"  # the loops it serves are stopped with task.cancel(), asyncio's own


async def cancelled_while(call: object, release: threading.Event) -> bool:
    """Cancel a task awaiting ``call`` while its thread blocks until ``release``: whether
    the task had ended before the thread was let go (it raises the cancellation either
    way)."""
    task = asyncio.get_running_loop().create_task(call)  # type: ignore[arg-type]
    await anyio.sleep(0.1)
    task.cancel()
    await anyio.sleep(0.2)
    ended_early = task.done()
    release.set()
    with anyio.fail_after(5), pytest.raises(asyncio.CancelledError):
        await task
    return ended_early


async def test_a_cancelled_task_ends_only_once_its_thread_has() -> None:
    release, finished = threading.Event(), threading.Event()

    def work() -> int:
        release.wait(5)
        finished.set()
        return 1

    assert not await cancelled_while(run_to_end(work), release)
    assert finished.is_set()


async def test_anyio_alone_leaves_the_thread_running() -> None:
    """Why the module is: the plain call lets the cancelled task go first."""
    release = threading.Event()
    assert await cancelled_while(to_thread.run_sync(release.wait, 5), release)


async def test_a_call_not_cancelled_answers_and_raises_as_the_function_does() -> None:
    assert await run_to_end(sum, [1, 2, 3]) == 6
    with pytest.raises(ZeroDivisionError):
        await run_to_end(divmod, 1, 0)


async def test_the_error_of_a_call_whose_caller_went_is_not_reported_as_unretrieved() -> None:
    release = threading.Event()
    seen: list[dict[str, object]] = []
    asyncio.get_running_loop().set_exception_handler(lambda _, context: seen.append(context))

    def failing() -> None:
        release.wait(5)
        raise RuntimeError("after the caller went")

    await cancelled_while(run_to_end(failing), release)
    await anyio.sleep(0.05)
    gc.collect()
    assert seen == []
