"""The graph's masks for a subset of its nodes, and the arcs among them."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from lom.routing.graph import EdgeSpec, Graph
from tests.lom.routing.test_search import PROPERTY, sites, table


@PROPERTY
@given(site=sites(), data=st.data())
def test_arcs_among_some_nodes_are_those_with_both_ends_among_them(site, data):
    graph = Graph.build(site.ids, [False] * len(site.ids), table(site.edges))
    closed = data.draw(st.lists(st.sampled_from(site.ids), unique=True, max_size=2))
    for node_id in closed:
        owned = [e for e in site.edges if e[0] == node_id]
        graph.set_node(
            node_id,
            out_of_service=True,
            edges=[EdgeSpec(e[1], e[2], e[3], True, e[4], i) for i, e in enumerate(owned)],
        )
    members = data.draw(st.lists(st.sampled_from(site.ids), unique=True))
    ok, alive = graph.restricted(np.array([graph.index(m) for m in members], np.int64))
    for node_id in site.ids:
        i = graph.index(node_id)
        assert alive[i] == (node_id in members)
        assert ok[i] == (node_id in members and node_id not in closed)
    arcs = sum(
        (a in members and b in members) * (2 if two else 1) for a, b, _, _, two in site.edges
    )
    assert graph.arcs_among(alive) == arcs
    assert graph.arcs_among(graph.alive) == graph.arcs


def test_a_removed_node_is_among_no_subset():
    graph = Graph.build(["a", "b"], [False, False], table([("a", "b", 1.0, "door", True)]))
    graph.remove_node("b")
    ok, alive = graph.restricted(np.array([0, 1], np.int64))
    assert (ok.tolist(), alive.tolist()) == ([1, 0], [1, 0])
    assert graph.arcs_among(alive) == 0
    assert graph.among(["b"], np.zeros(0, "S1")).tolist() == [1]  # its index, dead
