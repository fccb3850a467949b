"""Rules across the fields of one node, with the exact path of each offence."""

import pytest

from lom.errors import Invalid, LimitExceeded
from lom.node import NodeCreate
from lom.rules import check_node
from tests.factories import block, edge, feature, node, nv, tag


def _issues(doc, limit=63):
    with pytest.raises(Invalid) as caught:
        check_node(NodeCreate.model_validate(doc), nv_limit=limit)
    return [(i.loc, i.message) for i in caught.value.issues]


def test_a_valid_node_passes():
    check_node(NodeCreate.model_validate(node("a", edges=[edge("b")])), nv_limit=63)


def test_self_loop_and_duplicate_edges():
    found = _issues(node("a", edges=[edge("a"), edge("b"), edge("b")]))
    assert [loc for loc, _ in found] == [
        ("lom", "adjacency", "edges", 0, "to"),
        ("lom", "adjacency", "edges", 2),
    ]


def test_duplicate_variable_names_across_blocks():
    doc = node("a", blocks=[block("one", nv("nviX")), block("two", nv("nviY"), nv("nviX"))])
    assert [loc for loc, _ in _issues(doc)] == [
        ("lom", "control", "blocks", 1, "network_variables", 1, "name")
    ]


def test_duplicate_block_names():
    doc = node("a", blocks=[block("one"), block("one")])
    assert [loc for loc, _ in _issues(doc)] == [("lom", "control", "blocks", 1, "name")]


def test_performance_blocks_name_existing_variables():
    doc = node("a", blocks=[block("b", nv("nviX"))])
    doc["lom"]["performance"] = {
        "blocks": [
            {"name": "p", "kind": "servo-slew", "inputs": ["nviX", "nviMissing"], "outputs": []}
        ]
    }
    assert [loc for loc, _ in _issues(doc)] == [("lom", "performance", "blocks", 0, "inputs", 1)]


def test_duplicate_guids_and_tags_within_a_node():
    doc = node("a", features=[feature("g-1"), feature("g-1")], tags=[tag("t-1"), tag("t-1")])
    assert [loc for loc, _ in _issues(doc)] == [
        ("lom", "static_features", "features", 1, "guid"),
        ("lom", "dynamic_features", "tags", 1, "tag"),
    ]


def test_variable_feeding_itself():
    doc = node(
        "a", blocks=[block("b", nv("nvoX", "out", connections=[{"node": "a", "nv": "nvoX"}]))]
    )
    assert [loc for loc, _ in _issues(doc)] == [
        ("lom", "control", "blocks", 0, "network_variables", 0, "connections", 0)
    ]


def test_network_variable_limit_comes_from_the_caller():
    doc = node("a", blocks=[block("b", *(nv(f"nvi{i}") for i in range(5)))])
    check_node(NodeCreate.model_validate(doc), nv_limit=5)
    with pytest.raises(LimitExceeded) as caught:
        check_node(NodeCreate.model_validate(doc), nv_limit=4)
    assert caught.value.issues[0].loc == ("lom", "control")
    assert "at most 4" in caught.value.message
