"""The adjacency's revision: it moves with every change to the graph, and says what changed."""

import itertools
import json
from datetime import timedelta

import pytest
from sqlalchemy import select

from lom.access import SYSTEM
from lom.adjacency import MAX_DIFFICULTY
from lom.bundle import Bundle
from lom.errors import Invalid
from lom.node import NodeCreate
from lom.routing.search import Constraints
from storage import bundle, nodes, orm
from storage.bundle_reader import read_bundle
from storage.nodes import adjacency, variables
from storage.runtime import route_search
from storage.runtime.route_graph import RouteGraph


def node(node_id: str, *to: str) -> NodeCreate:
    edges = [{"to": t, "difficulty": 1.0} for t in to]
    return NodeCreate.model_validate(
        {"id": node_id, "name": node_id, "lom": {"adjacency": {"edges": edges}}}
    )


def test_a_new_node_an_edited_adjacency_and_a_deletion_each_move_it(session):
    start = adjacency.revision(session)
    nodes.create_node(session, node("a"), actor=SYSTEM)
    nodes.create_node(session, node("b", "a"), actor=SYSTEM)
    after_create = adjacency.revision(session)
    assert after_create == start + 2
    nodes.patch_node(
        session,
        "a",
        {"lom": {"adjacency": {"edges": [{"to": "b", "difficulty": 2}]}}},
        if_match=None,
        actor=SYSTEM,
    )
    assert adjacency.changes_since(session, after_create) == (after_create + 1, {"a"})
    nodes.delete_node(session, "b", if_match=None, detach=True, actor=SYSTEM)
    now, changed = adjacency.changes_since(session, after_create)
    assert now == after_create + 3
    assert changed == {"a", "b"}  # a lost its edge to b when b went


def test_other_changes_leave_it_alone(session):
    nodes.create_node(
        session,
        NodeCreate.model_validate(
            {
                "id": "lamp",
                "name": "Lamp",
                "lom": {
                    "control": {
                        "blocks": [
                            {
                                "name": "b",
                                "network_variables": [
                                    {"name": "nviOn", "direction": "in", "type": "SNVT_switch"}
                                ],
                            }
                        ]
                    }
                },
            }
        ),
        actor=SYSTEM,
    )
    before = adjacency.revision(session)
    variables.write_input(
        session,
        "lamp",
        "nviOn",
        {"value": 100, "state": 1},
        if_match=None,
        actor=SYSTEM,
        source="rest",
        max_future=timedelta(0),
    )
    nodes.patch_node(session, "lamp", {"name": "Reading lamp"}, if_match=None, actor=SYSTEM)
    assert adjacency.changes_since(session, before) == (before, set())


def test_an_import_changes_the_whole_graph(session):
    before = adjacency.revision(session)
    demo = Bundle(nodes=[node("x"), node("y", "x")])
    bundle.import_bundle(session, demo.device_types, demo.nodes, mode="create")
    now, changed = adjacency.changes_since(session, before)
    assert now == before + 1
    assert changed is adjacency.WHOLE_GRAPH


def test_a_failed_write_moves_nothing(session):
    from lom.errors import UnresolvedReference

    before = adjacency.revision(session)
    with pytest.raises(UnresolvedReference), session.begin_nested():
        nodes.create_node(session, node("c", "nowhere"), actor=SYSTEM)
    assert adjacency.revision(session) == before


def test_a_wiped_counter_starts_again(session):
    from sqlalchemy import delete

    from storage import orm

    session.execute(delete(orm.AdjacencyRevision))
    nodes.create_node(session, node("z"), actor=SYSTEM)
    assert adjacency.revision(session) == 1


@pytest.mark.parametrize("difficulty", [1.7e308, 1e9 * 1.000001])
def test_an_import_with_a_difficulty_past_the_bound_is_refused_and_stores_nothing(
    session, difficulty
):
    edges = [{"to": "a", "difficulty": 1.0}, {"to": "a", "difficulty": difficulty}]
    data = json.dumps(
        {
            "nodes": [
                {"id": "a", "name": "a"},
                {"id": "b", "name": "b", "lom": {"adjacency": {"edges": edges}}},
            ]
        }
    ).encode()
    device_types, items = read_bundle(data)  # validated as the import reads them
    with pytest.raises(Invalid) as refused:
        bundle.import_bundle(session, device_types, items, mode="create")
    assert refused.value.issues[0].loc == ("nodes", 1, "lom", "adjacency", "edges", 1, "difficulty")
    assert session.scalar(select(orm.Edge.difficulty).where(orm.Edge.difficulty > 1e9)) is None


def test_the_largest_difficulties_add_up_without_overflow(database, session):
    chain = ["c0", "c1", "c2", "c3"]
    nodes.create_node(session, node("c0"), actor=SYSTEM)
    for a, b in itertools.pairwise(chain):
        nodes.create_node(
            session,
            NodeCreate.model_validate(
                {
                    "id": b,
                    "name": b,
                    "lom": {"adjacency": {"edges": [{"to": a, "difficulty": MAX_DIFFICULTY}]}},
                }
            ),
            actor=SYSTEM,
        )
    graphs = RouteGraph(database, landmarks=0, background=False)
    try:
        found = route_search.route(session, graphs, "c0", "c3", Constraints())
    finally:
        graphs.close()
    assert found.cost == 3 * MAX_DIFFICULTY
