"""A budgeted worker process: answers, errors, the budget's stop reaching it, deaths."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator

import pytest

from lom.errors import Cancelled, Invalid, OutOfTime, OverBudget, Unavailable
from lom.routing.budget import UNLIMITED, Budget
from storage.runtime import processes
from storage.runtime.processes import BudgetedWorker


# what the worker runs: module-level, so that they pickle by name
def count(n: int, *, budget: Budget) -> int:
    for _ in range(n):
        budget.spend(1)
    return os.getpid()


def spin(*, budget: Budget) -> None:
    while True:
        budget.spend(0)
        time.sleep(0.001)


def ignore_the_budget(*, budget: Budget) -> None:
    time.sleep(60)


def refuse(*, budget: Budget) -> None:
    raise Invalid("no such thing", loc=("what",))


def crash(*, budget: Budget) -> None:
    raise KeyError("a bug")


def die(*, budget: Budget) -> None:
    os._exit(3)


@pytest.fixture
def worker() -> Iterator[BudgetedWorker]:
    made = BudgetedWorker("test")
    yield made
    made.close()


def test_the_answer_and_the_work_done_come_back(worker):
    budget = Budget(1000, 30, kind="experiment")
    pid = worker.call(count, (250,), budget)
    assert pid != os.getpid()
    assert budget.used == 250
    assert worker.call(count, (10,), budget) == pid  # the same worker, kept
    assert budget.used == 260


def test_the_work_limit_holds_in_the_worker(worker):
    budget = Budget(100, 30, kind="experiment", work_setting="LOM_X")
    with pytest.raises(OverBudget) as refused:
        worker.call(count, (500,), budget)
    assert refused.value.extra["limit"] == "LOM_X"
    assert budget.used == 101


def test_the_deadline_stops_the_work_and_names_the_setting(worker):
    budget = Budget(UNLIMITED, 0.5, kind="experiment", time_setting="LOM_Y")
    started = time.monotonic()
    with pytest.raises(OutOfTime) as late:
        worker.call(spin, (), budget)
    # spin never ends by itself: any bound proves the deadline stopped it; a loaded machine
    # (a second suite beside this one) took more than 3 s to hand the call over and back
    assert time.monotonic() - started < 10
    assert late.value.extra["seconds"] == 0.5
    assert late.value.extra["limit"] == "LOM_Y"
    assert worker.call(count, (1,), Budget.unlimited())  # still serving


def test_a_client_that_leaves_stops_the_work(worker):
    budget = Budget(UNLIMITED, 30, kind="experiment")
    threading.Timer(0.3, budget.cancel).start()
    started = time.monotonic()
    with pytest.raises(Cancelled):
        worker.call(spin, (), budget)
    assert time.monotonic() - started < 2


def test_work_that_never_checks_is_killed_after_the_grace(worker, monkeypatch):
    monkeypatch.setattr(processes, "STOP_GRACE_S", 0.3)
    budget = Budget(UNLIMITED, 0.3, kind="experiment")
    started = time.monotonic()
    with pytest.raises(OutOfTime):
        worker.call(ignore_the_budget, (), budget)
    assert time.monotonic() - started < 5
    assert worker.call(count, (1,), Budget.unlimited())  # a fresh worker


def test_domain_errors_come_back_as_themselves_and_bugs_as_bugs(worker):
    with pytest.raises(Invalid) as refused:
        worker.call(refuse, (), Budget.unlimited())
    assert refused.value.issues[0].loc == ("what",)
    with pytest.raises(RuntimeError, match="KeyError"):
        worker.call(crash, (), Budget.unlimited())


def test_a_worker_that_dies_is_replaced(worker):
    with pytest.raises(Unavailable, match="died"):
        worker.call(die, (), Budget.unlimited())
    assert worker.call(count, (3,), Budget.unlimited())


def test_a_closed_worker_takes_no_more_work(worker):
    worker.call(count, (1,), Budget.unlimited())
    worker.close()
    with pytest.raises(Unavailable, match="stopping"):
        worker.call(count, (1,), Budget.unlimited())


def test_a_worker_that_died_idle_is_replaced_before_the_next_call(worker):
    first = worker.call(count, (1,), Budget.unlimited())
    os.kill(first, 9)
    time.sleep(0.2)
    assert worker.call(count, (1,), Budget.unlimited()) not in (first, os.getpid())
