"""The experiments' cache: one computation per key, failures remembered, one at a time."""

import threading
import time

import pytest

from lom.errors import Cancelled, NoRoute, OutOfTime, Unavailable
from lom.routing.budget import UNLIMITED, Budget
from sim_bridge import experiment_runs, experiments
from sim_bridge.experiment_runs import ExperimentRuns


def test_concurrent_requests_for_one_key_share_one_computation():
    runs = ExperimentRuns()
    calls = []
    release = threading.Event()

    def compute():
        calls.append(1)
        release.wait(5)
        return {"runs": []}, {}

    answers = []
    threads = [
        threading.Thread(target=lambda: answers.append(runs.get("gait", ("k",), {}, compute)))
        for _ in range(4)
    ]
    for t in threads:
        t.start()
    time.sleep(0.2)
    release.set()
    for t in threads:
        t.join(5)
    assert len(calls) == 1
    assert len(answers) == 4
    assert all(a is answers[0] for a in answers)


def test_a_failure_is_remembered_not_recomputed():
    runs = ExperimentRuns()
    calls = []

    def compute():
        calls.append(1)
        raise NoRoute("the robot fell over")

    for _ in range(3):
        with pytest.raises(NoRoute):
            runs.get("gait", ("bad",), {}, compute)
    assert len(calls) == 1


def test_a_second_experiment_waits_its_turn_or_hears_503(monkeypatch):
    monkeypatch.setattr(experiment_runs, "WAIT_S", 0.3)
    runs = ExperimentRuns()
    release = threading.Event()
    first = threading.Thread(
        target=lambda: runs.get("gait", ("a",), {}, lambda: (release.wait(5), ({}, {}))[1])
    )
    first.start()
    time.sleep(0.1)
    with pytest.raises(Unavailable):
        runs.get("gait", ("b",), {}, lambda: ({}, {}))
    release.set()
    first.join(5)
    assert runs.get("gait", ("b",), {}, lambda: ({"ok": True}, {})).result == {"ok": True}


def test_a_run_stopped_by_its_budget_is_not_remembered_as_a_failure():
    runs = ExperimentRuns()
    budget = Budget(UNLIMITED, 1e-6, time_setting="LOM_EXPERIMENT_MAX_SECONDS")

    def late():
        budget.spend(1)
        return {}, {}

    with pytest.raises(OutOfTime):
        runs.get("gait", ("k",), {}, late, budget)
    assert runs.get("gait", ("k",), {}, lambda: ({"ok": True}, {})).result == {"ok": True}


def test_a_cancelled_learning_walk_stops_at_its_next_step():
    budget = Budget(UNLIMITED, None, kind="experiment")
    budget.cancel()
    with pytest.raises(Cancelled):
        experiments.learning(50, 2000, budget=budget)
    assert 0 < budget.used < 1000  # one step's ticks, not fifty seeds' worth


def test_a_waiting_request_gives_up_when_its_client_has_gone():
    runs = ExperimentRuns()
    release = threading.Event()
    first = threading.Thread(
        target=lambda: runs.get("gait", ("a",), {}, lambda: (release.wait(10), ({}, {}))[1])
    )
    first.start()
    time.sleep(0.05)
    budget = Budget(UNLIMITED, None)
    threading.Timer(0.1, budget.cancel).start()
    try:
        with pytest.raises(Cancelled):
            runs.get("gait", ("b",), {}, lambda: ({}, {}), budget)
        assert first.is_alive()  # it gave up while the running one still held its turn
    finally:
        release.set()
        first.join(10)


def test_in_a_worker_process_the_same_results_and_the_same_stops(session):
    from lom.access import SYSTEM
    from lom.experiments import ExperimentQuery
    from sim_bridge.seed import seed
    from storage.files.blobs import DatabaseBlobs
    from storage.runtime.processes import BudgetedWorker

    seed(session, DatabaseBlobs(chunk_bytes=64 * 1024))
    here, there = ExperimentRuns(), ExperimentRuns(BudgetedWorker("experiments"))
    try:
        for name, query in (
            ("learning", ExperimentQuery(seeds=2, steps=60)),
            ("gait", ExperimentQuery(seconds=10)),
        ):
            answers = [
                runs.get(name, *runs.plan(session, SYSTEM, name, query)) for runs in (here, there)
            ]
            assert answers[0].result == answers[1].result
            assert answers[0].series == answers[1].series
        budget = Budget(
            UNLIMITED, 0.2, kind="experiment", time_setting="LOM_EXPERIMENT_MAX_SECONDS"
        )
        query = ExperimentQuery(seeds=50, steps=2000)
        with pytest.raises(OutOfTime):
            there.get("learning", *there.plan(session, SYSTEM, "learning", query, budget), budget)
        assert budget.used > 0  # the worker's ticks, charged to the request
    finally:
        there.close()
