"""The experiments' cache: one computation per key, failures remembered, one at a time."""

import threading
import time

import pytest

from lom.errors import NoRoute, Unavailable
from sim_bridge import experiment_runs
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
