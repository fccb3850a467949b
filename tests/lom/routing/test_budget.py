"""Budgets of route search: work counted alike every run, refused over it, stopped by the flag."""

import threading
import time

import numpy as np
import pytest
from pydantic import ValidationError

from lom.adjacency import MAX_DIFFICULTY, Edge
from lom.errors import Cancelled, OutOfTime, OverBudget
from lom.routing.budget import UNLIMITED, Budget
from lom.routing.graph import EdgeTable, Graph
from lom.routing.landmarks import choose
from lom.routing.search import Constraints, Router

SIDE = 60


def grid(side: int = SIDE, weight: float | None = None) -> Router:
    """A side x side grid of two-way edges, seeded weights (or all ``weight``)."""
    rng = np.random.default_rng(5)
    ids = [f"g{i}" for i in range(side * side)]
    owner, to = [], []
    for i in range(side * side):
        if i % side < side - 1:
            owner.append(i)
            to.append(i + 1)
        if i + side < side * side:
            owner.append(i)
            to.append(i + side)
    m = len(owner)
    names = np.array([s.encode() for s in ids], dtype=np.bytes_)
    w = np.full(m, weight) if weight is not None else rng.uniform(1.0, 5.0, m)
    table = EdgeTable(
        owner=names[owner],
        to=names[to],
        difficulty=w,
        kind=["corridor"] * m,
        step_free=np.ones(m, np.bool_),
        two_way=np.ones(m, np.bool_),
        position=np.zeros(m, np.int16),
    )
    graph = Graph.build(names, np.zeros(len(ids), np.bool_), table)
    return Router(graph, choose(graph, 4))


@pytest.fixture(scope="module")
def router() -> Router:
    return grid()


def corner_to_corner(router: Router, k: int, budget: Budget, **constraints):
    return router.k_shortest(0, SIDE * SIDE - 1, k, Constraints(**constraints), budget=budget)


def test_the_work_counted_is_the_same_every_run(router):
    first, second = Budget(UNLIMITED, None), Budget(UNLIMITED, None)
    a = corner_to_corner(router, 5, first)
    b = corner_to_corner(router, 5, second)
    assert [p.cost for p in a] == [p.cost for p in b]
    assert first.used == second.used > 0


def test_a_search_over_its_work_is_refused_naming_the_limit_and_what_to_lower(router):
    needed = Budget(UNLIMITED, None)
    corner_to_corner(router, 5, needed)
    short = Budget(needed.used // 2, None, work_setting="LOM_ROUTE_MAX_WORK", lower=("k",))
    with pytest.raises(OverBudget) as refused:
        corner_to_corner(router, 5, short)
    assert refused.value.extra["limit"] == "LOM_ROUTE_MAX_WORK"
    assert refused.value.extra["lower"] == ["k"]
    assert "LOM_ROUTE_MAX_WORK" in refused.value.message
    assert short.used <= needed.used // 2 + 1000  # it stopped where the budget ran out
    exact = Budget(needed.used, None)
    assert len(corner_to_corner(router, 5, exact)) == 5  # just enough is enough


def test_hop_limited_labels_count_against_the_budget(router):
    start = (SIDE // 2) * SIDE  # across the grid along its middle row
    end, fewest = start + SIDE - 1, SIDE - 1
    free = Budget(UNLIMITED, None)
    best = router.shortest(start, end, budget=free)
    assert best is not None
    assert best.hops > fewest  # so the hop bound needs the label search
    bounded = Budget(UNLIMITED, None)
    found = router.shortest(start, end, Constraints(max_hops=fewest), budget=bounded)
    assert found is not None
    assert found.hops == fewest
    assert bounded.used > free.used
    with pytest.raises(OverBudget):
        router.shortest(
            start, end, Constraints(max_hops=fewest), budget=Budget(free.used + 10, None)
        )


def test_a_flag_set_before_the_search_stops_it_at_once(router):
    budget = Budget(UNLIMITED, None)
    budget.cancel()
    with pytest.raises(Cancelled):
        corner_to_corner(router, 10, budget)
    assert budget.used <= 2000  # its first check, and one search call's overhead


def test_the_deadline_stops_a_long_k_best_search_midway():
    # equal weights: a great many ties, so the k best take long
    router = grid(side=90, weight=1.0)
    full = Budget(UNLIMITED, None)
    started = time.perf_counter()
    router.k_shortest(0, 90 * 90 - 1, 6, budget=full)
    took = time.perf_counter() - started
    timed = Budget(UNLIMITED, took / 10, time_setting="LOM_ROUTE_MAX_SECONDS", lower=("k",))
    with pytest.raises(OutOfTime) as late:
        router.k_shortest(0, 90 * 90 - 1, 6, budget=timed)
    assert late.value.extra["limit"] == "LOM_ROUTE_MAX_SECONDS"
    assert timed.used < full.used / 2


def test_a_released_budget_leaves_a_shared_flag_to_the_next_work():
    """A worker process's flag serves call after call: the deadline of work that is over,
    passing while the next runs, must not stop it."""
    flag = np.zeros(1, np.uint8)
    done = Budget(UNLIMITED, 0.05, stop=flag)
    done.release()
    following = Budget(UNLIMITED, None, stop=flag)
    time.sleep(0.2)  # past the first deadline: the watchdog has woken for it
    following.spend(1)  # not stopped
    assert int(flag[0]) == 0
    live = Budget(UNLIMITED, 0.05, stop=np.zeros(1, np.uint8))
    time.sleep(0.2)
    assert int(live.stop[0]) != 0  # an unreleased one is stopped by the watchdog


def test_another_thread_can_stop_a_search_inside_a_kernel():
    router = grid(side=90, weight=1.0)
    full = Budget(UNLIMITED, None)
    router.shortest(0, 90 * 90 - 1, Constraints(max_hops=178), budget=full)
    stopped = Budget(UNLIMITED, None)
    errors: list[BaseException] = []

    def search():
        try:
            for _ in range(1000):  # until cancelled
                router.shortest(0, 90 * 90 - 1, Constraints(max_hops=178), budget=stopped)
        except Cancelled as exc:
            errors.append(exc)

    worker = threading.Thread(target=search)
    worker.start()
    time.sleep(0.05)
    stopped.cancel()
    worker.join(timeout=60)
    assert not worker.is_alive()
    assert errors, "the search was never stopped"
    assert stopped.used < 1000 * full.used


def test_the_cost_is_the_work_in_plain_requests():
    budget = Budget(UNLIMITED, None, kind="route")
    assert budget.cost == 1.0
    budget.spend(100_000)
    assert budget.cost == pytest.approx(1.0 + 100_000 / 50_000)


def test_difficulties_are_bounded_so_no_sum_overflows():
    assert Edge(to="b", difficulty=MAX_DIFFICULTY).difficulty == MAX_DIFFICULTY
    with pytest.raises(ValidationError) as refused:
        Edge(to="b", difficulty=1.7e308)
    assert refused.value.errors()[0]["loc"] == ("difficulty",)
    # the largest difficulties along the longest route a graph can hold stay finite
    assert np.isfinite(MAX_DIFFICULTY * 2**31)


def test_a_stored_difficulty_past_the_bound_is_held_at_it_not_read_as_no_route():
    names = np.array([b"a", b"b", b"c"], dtype=np.bytes_)
    table = EdgeTable(
        owner=names[[0, 1]],
        to=names[[1, 2]],
        difficulty=np.array([1.7e308, 1.7e308]),
        kind=["corridor", "corridor"],
        step_free=np.ones(2, np.bool_),
        two_way=np.ones(2, np.bool_),
        position=np.zeros(2, np.int16),
    )
    graph = Graph.build(names, np.zeros(3, np.bool_), table)
    path = Router(graph, choose(graph, 1)).shortest(0, 2)
    assert path is not None
    assert path.cost == 2 * MAX_DIFFICULTY
