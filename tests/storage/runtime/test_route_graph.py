"""The graph in memory follows the database: patched by revision, reloaded after an import."""

import itertools
import threading
import time

import pytest
from sqlalchemy import update

from lom.access import SYSTEM
from lom.bundle import Bundle
from lom.errors import Cancelled, NoRoute, OverBudget
from lom.node import NodeCreate
from lom.routing.budget import UNLIMITED, Budget
from lom.routing.search import Constraints
from storage import bundle, nodes, orm
from storage.runtime import route_search
from storage.runtime.route_graph import RouteGraph

LINE = [f"p{i}" for i in range(12)]


def node(node_id: str, *to: tuple[str, float], **fields) -> NodeCreate:
    edges = [{"to": t, "difficulty": w} for t, w in to]
    return NodeCreate.model_validate(
        {"id": node_id, "name": node_id, "lom": {"adjacency": {"edges": edges}}, **fields}
    )


@pytest.fixture
def line(session):
    """p0 - p1 - ... - p11, two-way edges of difficulty 1."""
    nodes.create_node(session, node(LINE[0]), actor=SYSTEM)
    for a, b in itertools.pairwise(LINE):
        nodes.create_node(session, node(b, (a, 1.0)), actor=SYSTEM)


@pytest.fixture
def graphs(database):
    found = RouteGraph(database, landmarks=2)
    yield found
    found.close()


def cost(session, graphs, a, b, **constraints):
    return route_search.route(session, graphs, a, b, Constraints(**constraints)).cost


def wait_for(graphs, session, ready, seconds=30.0):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        status = graphs.status(session)
        if ready(status):
            return status
        time.sleep(0.02)
    pytest.fail(f"the graph never got there: {graphs.status(session)}")


def test_landmarks_come_in_the_background(session, graphs, line):
    assert cost(session, graphs, "p0", "p11") == 11.0
    wait_for(graphs, session, lambda s: s.landmarks == 2)
    nodes.create_node(session, node("shortcut", ("p0", 0.1), ("p11", 0.1)), actor=SYSTEM)
    assert cost(session, graphs, "p0", "p11") == 0.2
    wait_for(graphs, session, lambda s: s.stale_landmarks == 0 and s.landmarks == 2)
    assert cost(session, graphs, "p1", "p10") == 2.2


def test_edits_are_patched_in_and_broken_landmarks_recomputed(session, database, line):
    graphs = RouteGraph(database, landmarks=2, background=False)
    assert cost(session, graphs, "p0", "p11") == 11.0
    assert graphs.status(session).landmarks == 0  # searches go on without them
    graphs.settle()
    assert graphs.status(session).landmarks == 2
    nodes.patch_node(
        session,
        "p11",
        {
            "lom": {
                "adjacency": {
                    "edges": [{"to": "p10", "difficulty": 1}, {"to": "p0", "difficulty": 0.5}]
                }
            }
        },
        if_match=None,
        actor=SYSTEM,
    )
    revision = graphs.revision
    assert cost(session, graphs, "p0", "p11") == 0.5
    assert cost(session, graphs, "p1", "p10") == 2.5  # p1 p0 p11 p10
    assert graphs.revision == revision + 1
    assert graphs.status(session).stale_landmarks >= 1  # the shortcut broke a bound
    graphs.settle()
    status = graphs.status(session)
    assert (status.stale_landmarks, status.landmarks, status.nodes) == (0, 2, 12)
    assert cost(session, graphs, "p2", "p9") == 4.5


def test_a_node_out_of_service_and_back(session, graphs, line):
    nodes.create_node(session, node("bypass", ("p3", 4.0), ("p7", 4.0)), actor=SYSTEM)
    assert cost(session, graphs, "p3", "p7") == 4.0
    nodes.patch_node(session, "p5", {"in_service": False}, if_match=None, actor=SYSTEM)
    assert cost(session, graphs, "p3", "p7") == 8.0
    nodes.patch_node(session, "p5", {"in_service": True}, if_match=None, actor=SYSTEM)
    assert cost(session, graphs, "p3", "p7") == 4.0


def test_an_import_reloads_the_whole_graph(session, graphs, line):
    assert cost(session, graphs, "p0", "p11") == 11.0
    demo = Bundle(nodes=[node("x", ("p0", 2.0)), node("y", ("x", 1.0), ("p11", 1.0))])
    bundle.import_bundle(session, demo.device_types, demo.nodes, mode="create")
    assert cost(session, graphs, "p0", "p11") == 4.0
    assert graphs.status(session).nodes == 14


def test_a_wiped_counter_reloads(session, graphs, line):
    assert cost(session, graphs, "p0", "p11") == 11.0
    session.execute(update(orm.AdjacencyRevision).values(revision=0))
    nodes.create_node(session, node("shortcut", ("p0", 1.0), ("p11", 1.0)), actor=SYSTEM)
    assert cost(session, graphs, "p0", "p11") == 2.0


def test_many_new_edges_on_one_node_grow_its_run(session, graphs, line):
    assert cost(session, graphs, "p0", "p11") == 11.0
    hub = [(p, 0.25) for p in LINE]
    nodes.create_node(session, node("hub", *hub), actor=SYSTEM)
    assert cost(session, graphs, "p0", "p11") == 0.5
    nodes.patch_node(
        session,
        "hub",
        {"lom": {"adjacency": {"edges": [{"to": "p0", "difficulty": 1}]}}},
        if_match=None,
        actor=SYSTEM,
    )
    assert cost(session, graphs, "p0", "p11") == 11.0
    assert cost(session, graphs, "hub", "p2") == 3.0


def test_a_route_over_its_budget_is_refused_and_the_graph_stays_usable(session, graphs, line):
    needed = Budget(UNLIMITED, None)
    route_search.route(session, graphs, "p0", "p11", Constraints(), k=3, budget=needed)
    short = Budget(needed.used - 1, None, work_setting="LOM_ROUTE_MAX_WORK", lower=("k",))
    with pytest.raises(OverBudget) as refused:
        route_search.route(session, graphs, "p0", "p11", Constraints(), k=3, budget=short)
    assert refused.value.extra["limit"] == "LOM_ROUTE_MAX_WORK"
    assert cost(session, graphs, "p0", "p11") == 11.0


def test_the_searches_explaining_no_route_spend_from_the_same_budget(session, graphs, line):
    explained = Budget(UNLIMITED, None)
    with pytest.raises(NoRoute):
        route_search.route(session, graphs, "p0", "p11", Constraints(max_hops=3), budget=explained)
    searched = Budget(UNLIMITED, None)
    route_search.route(session, graphs, "p0", "p3", Constraints(max_hops=3), budget=searched)
    assert explained.used > searched.used
    with pytest.raises(OverBudget):
        route_search.route(
            session,
            graphs,
            "p0",
            "p11",
            Constraints(max_hops=3),
            budget=Budget(explained.used - 1, None),
        )


def test_a_cancelled_search_stops_waiting_for_the_graph(database, session, graphs, line):
    assert cost(session, graphs, "p0", "p11") == 11.0
    held, release = threading.Event(), threading.Event()

    def hold() -> None:
        with database.read() as other, graphs.routing(other):
            held.set()
            release.wait(30)

    holder = threading.Thread(target=hold)
    holder.start()
    try:
        assert held.wait(30)
        budget = Budget(UNLIMITED, None)
        threading.Timer(0.1, budget.cancel).start()
        with pytest.raises(Cancelled):
            route_search.route(session, graphs, "p0", "p11", Constraints(), budget=budget)
        assert holder.is_alive()  # it gave up while the graph was still held
    finally:
        release.set()
        holder.join(30)
    assert cost(session, graphs, "p0", "p11") == 11.0
