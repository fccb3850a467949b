"""The adjacency's revision: it moves with every change to the graph, and says what changed."""

import pytest

from lom.access import SYSTEM
from lom.node import NodeCreate
from lom.transfer import Bundle
from storage import adjacency, bundle, nodes, variables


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
        session, "lamp", "nviOn", {"value": 100, "state": 1}, if_match=None, actor=SYSTEM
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
