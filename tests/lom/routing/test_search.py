"""Property tests against networkx: exact costs, k best routes, hop bounds, edits, agents."""

import itertools
from dataclasses import dataclass

import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lom.agents import AgentTask, Exit, NodeView, run
from lom.routing.graph import EdgeSpec, EdgeTable, Graph
from lom.routing.landmarks import Landmarks, choose
from lom.routing.search import Constraints, Router

KINDS = ["corridor", "door", "stairs", "lift"]
RELATIVE = 1e-9
PROPERTY = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@dataclass(frozen=True)
class Site:
    ids: list[str]
    edges: list[tuple[str, str, float, str, bool]]
    """(owner, to, difficulty, kind, two_way); at most one edge per pair of nodes."""

    def graph(self, landmarks: int) -> Router:
        graph = Graph.build(self.ids, [False] * len(self.ids), table(self.edges))
        marks = choose(graph, landmarks) if landmarks else Landmarks.none(graph.n)
        return Router(graph, marks)

    def reference(self, step_free: bool = False, avoid: frozenset[str] = frozenset()) -> nx.DiGraph:
        g = nx.DiGraph()
        g.add_nodes_from(self.ids)
        for a, b, w, kind, two_way in self.edges:
            if (step_free and kind == "stairs") or kind in avoid:
                continue
            for x, y in [(a, b), (b, a)] if two_way else [(a, b)]:
                g.add_edge(x, y, weight=w)
        return g


def table(edges):
    return EdgeTable(
        owner=np.array([e[0].encode() for e in edges], dtype=np.bytes_),
        to=np.array([e[1].encode() for e in edges], dtype=np.bytes_),
        difficulty=np.array([e[2] for e in edges], dtype=np.float64),
        kind=[e[3] for e in edges],
        step_free=np.array([e[3] != "stairs" for e in edges], dtype=np.bool_),
        two_way=np.array([e[4] for e in edges], dtype=np.bool_),
        position=np.arange(len(edges), dtype=np.int16),
    )


@st.composite
def sites(draw, max_nodes=14):
    n = draw(st.integers(2, max_nodes))
    ids = [f"n{i}" for i in range(n)]
    pairs = [(a, b) for a in range(n) for b in range(a + 1, n)]
    chosen = draw(st.lists(st.sampled_from(pairs), unique=True, max_size=min(len(pairs), 3 * n)))
    # small integers make ties; a few fractions keep sums honest
    weight = st.one_of(st.integers(1, 4).map(float), st.floats(0.1, 9.0, allow_nan=False))
    edges = []
    for a, b in chosen:
        if draw(st.booleans()):
            a, b = b, a
        edges.append(
            (ids[a], ids[b], draw(weight), draw(st.sampled_from(KINDS)), draw(st.booleans()))
        )
    return Site(ids, edges)


def nx_cost(g, a, b):
    try:
        return nx.dijkstra_path_length(g, a, b)
    except nx.NetworkXNoPath:
        return None


def close(x, y):
    return abs(x - y) <= RELATIVE * max(1.0, abs(y))


@PROPERTY
@given(site=sites(), landmarks=st.sampled_from([0, 1, 3]), step_free=st.booleans())
def test_route_costs_equal_networkx_for_every_pair(site, landmarks, step_free):
    router = site.graph(landmarks)
    g = site.reference(step_free=step_free)
    for a, b in itertools.permutations(site.ids, 2):
        path = router.shortest(
            router.graph.index(a), router.graph.index(b), Constraints(step_free=step_free)
        )
        expected = nx_cost(g, a, b)
        assert (path is None) == (expected is None), (a, b)
        if path is not None:
            assert close(path.cost, expected)
            walked = sum(router.graph.f_w[s] for s in path.arcs)
            assert close(walked, path.cost)
            assert path.nodes[0] == router.graph.index(a)
            assert path.nodes[-1] == router.graph.index(b)


@PROPERTY
@given(site=sites(max_nodes=9), k=st.integers(1, 5), avoid=st.sampled_from(["", "lift"]))
def test_k_best_routes_equal_networkx_shortest_simple_paths(site, k, avoid):
    kinds = frozenset([avoid]) if avoid else frozenset()
    router = site.graph(2)
    g = site.reference(avoid=kinds)
    for a, b in itertools.islice(itertools.permutations(site.ids, 2), 12):
        found = router.k_shortest(
            router.graph.index(a), router.graph.index(b), k, Constraints(avoid=kinds)
        )
        try:
            expected = [
                nx.path_weight(g, p, "weight")
                for p in itertools.islice(nx.shortest_simple_paths(g, a, b, "weight"), k)
            ]
        except nx.NetworkXNoPath:
            expected = []
        assert len(found) == len(expected)
        for path, cost in zip(found, expected, strict=True):
            assert close(path.cost, cost)
            assert len(set(path.nodes)) == len(path.nodes)  # loopless
        assert len({p.nodes for p in found}) == len(found)


@PROPERTY
@given(site=sites(max_nodes=8), k=st.integers(2, 4), hops=st.integers(1, 4))
def test_k_best_routes_within_a_hop_bound(site, k, hops):
    router = site.graph(2)
    g = site.reference()
    for a, b in itertools.islice(itertools.permutations(site.ids, 2), 12):
        found = router.k_shortest(
            router.graph.index(a), router.graph.index(b), k, Constraints(max_hops=hops)
        )
        expected = sorted(
            nx.path_weight(g, p, "weight") for p in nx.all_simple_paths(g, a, b, cutoff=hops)
        )[:k]
        assert [p.hops <= hops for p in found] == [True] * len(found)
        assert len(found) == len(expected)
        for path, cost in zip(found, expected, strict=True):
            assert close(path.cost, cost)


@PROPERTY
@given(site=sites(max_nodes=8), hops=st.integers(1, 4))
def test_hop_bounded_routes_are_the_cheapest_within_the_bound(site, hops):
    router = site.graph(2)
    g = site.reference()
    for a, b in itertools.permutations(site.ids, 2):
        path = router.shortest(
            router.graph.index(a), router.graph.index(b), Constraints(max_hops=hops)
        )
        costs = [nx.path_weight(g, p, "weight") for p in nx.all_simple_paths(g, a, b, cutoff=hops)]
        assert (path is None) == (not costs)
        if path is not None:
            assert path.hops <= hops
            assert close(path.cost, min(costs))


EDIT = st.tuples(
    st.sampled_from(["edges", "remove", "close", "open", "new"]),
    st.integers(0, 11),
    st.lists(st.tuples(st.integers(0, 11), st.floats(0.1, 5.0), st.booleans()), max_size=3),
)


@PROPERTY
@given(site=sites(max_nodes=10), edits=st.lists(EDIT, max_size=8), recompute=st.booleans())
def test_edits_patch_the_graph_exactly(site, edits, recompute):
    from lom.routing.landmarks import column

    router = site.graph(3)
    graph, marks = router.graph, router.landmarks
    ids = list(site.ids)
    owned = {i: [e for e in site.edges if e[0] == i] for i in ids}
    gone: set[str] = set()
    closed: set[str] = set()
    for action, who, new in edits:
        owner = ids[who % len(ids)]
        if action == "new":
            owner = f"x{len(ids)}"
            ids.append(owner)
            graph.ensure_node(owner)
            owned[owner] = []
        if owner in gone and action != "new":
            continue
        if action == "remove":
            # a deletion detaches the edges pointing at the node, as the store does
            for other, edges in owned.items():
                if other != owner and any(e[1] == owner for e in edges):
                    owned[other] = [e for e in edges if e[1] != owner]
                    graph.set_node(other, out_of_service=other in closed, edges=specs(owned[other]))
            graph.remove_node(owner)
            gone.add(owner)
            owned[owner] = []
        else:
            if action in ("edges", "new"):
                owned[owner] = [
                    (owner, ids[to % len(ids)], w, "corridor", two)
                    for to, w, two in new
                    if ids[to % len(ids)] not in (owner, *gone)
                ]
            if action == "close":
                closed.add(owner)
            elif action == "open":
                closed.discard(owner)
            graph.set_node(owner, out_of_service=owner in closed, edges=specs(owned[owner]))
        router.fit()
        marks.check(graph.take_inserted())
        marks.fit(graph)
        if recompute:
            for stale in sorted(marks.stale):
                lf, lt = column(graph.copy(), marks.nodes[stale])
                assert marks.install(graph, stale, lf, lt)
    g = nx.DiGraph()
    usable = [i for i in ids if i not in gone and i not in closed]
    g.add_nodes_from(usable)
    for edges in owned.values():
        for a, b, w, _, two in edges:
            for x, y in [(a, b), (b, a)] if two else [(a, b)]:
                if x in usable and y in usable and (not g.has_edge(x, y) or g[x][y]["weight"] > w):
                    g.add_edge(x, y, weight=w)
    for a, b in itertools.permutations(ids, 2):
        s, t = graph.index(a), graph.index(b)
        if a in gone or b in gone:
            assert s is None or t is None
            continue
        path = router.shortest(s, t)
        expected = None if a in closed or b in closed else nx_cost(g, a, b)
        assert (path is None) == (expected is None), (a, b)
        if path is not None:
            assert close(path.cost, expected)


def specs(edges):
    return [EdgeSpec(e[1], e[2], e[3], True, e[4], i) for i, e in enumerate(edges)]


def reader(site: Site, closed=frozenset(), tags=None, features=None):
    tags, features = tags or {}, features or {}

    def read(node_id):
        exits = [
            Exit(b, w, k, k != "stairs", None, a, False)
            for a, b, w, k, _ in site.edges
            if a == node_id
        ]
        exits += [
            Exit(a, w, k, k != "stairs", None, a, True)
            for a, b, w, k, two in site.edges
            if two and b == node_id
        ]
        return NodeView(
            node_id, node_id, None, node_id not in closed, exits,
            features.get(node_id, []), tags.get(node_id, []),
        )  # fmt: skip

    return read


@PROPERTY
@given(site=sites(max_nodes=10), step_free=st.booleans(), data=st.data())
def test_agents_find_routes_as_cheap_as_the_central_search(site, step_free, data):
    g = site.reference(step_free=step_free)
    closed = frozenset(data.draw(st.lists(st.sampled_from(site.ids), max_size=2)))
    open_g = g.subgraph([i for i in site.ids if i not in closed])
    a, b = data.draw(st.permutations(site.ids))[:2]
    task = AgentTask.model_validate({"task": "route", "from": a, "to": b, "step_free": step_free})
    outcome = run(task, 1000, reader(site, closed))
    expected = None if a in closed or b in closed else nx_cost(open_g, a, b)
    if expected is None:
        assert outcome.status == "failed"
        assert outcome.result is None
    else:
        assert outcome.status == "done"
        assert close(outcome.result.cost, expected)
        assert outcome.visits == len(outcome.trace) <= len(site.ids)
        assert not closed & set(outcome.result.nodes)
    if outcome.visits > 1:  # one visit less is not enough
        short = run(task, outcome.visits - 1, reader(site, closed))
        assert short.status == "exhausted"
        assert "budget" in short.message


@PROPERTY
@given(site=sites(max_nodes=10), data=st.data())
def test_agents_locate_the_nearest_tag_and_feature(site, data):
    holders = data.draw(st.lists(st.sampled_from(site.ids), min_size=1, max_size=3, unique=True))
    start = data.draw(st.sampled_from(site.ids))
    others = [h for h in holders if h != start]
    shut = frozenset(data.draw(st.lists(st.sampled_from(others)))) if others else frozenset()
    g = site.reference()
    g_open = g.subgraph([i for i in site.ids if i not in shut])
    features = {h: [{"guid": f"phone-{h}", "kind": "telephone", "label": "Phone"}] for h in holders}
    outcome = run(
        AgentTask.model_validate({"task": "nearest", "from": start, "kind": "telephone"}),
        1000,
        reader(site, shut, features=features),
    )
    costs = [
        c
        for h in holders
        if h not in shut and (c := nx_cost(g_open, start, h) if h != start else 0.0) is not None
    ]
    if not costs:
        assert outcome.status == "failed"
    else:
        assert outcome.status == "done"
        assert close(outcome.result.cost, min(costs))
        assert outcome.result.found.feature["kind"] == "telephone"
    located = run(
        AgentTask.model_validate({"task": "locate", "from": start, "tag": "tag-1"}),
        1000,
        reader(site, tags={holders[0]: ["tag-1"]}),
    )
    expected = 0.0 if holders[0] == start else nx_cost(g, start, holders[0])
    assert (located.status == "done") == (expected is not None)
    if expected is not None:
        assert located.result.found.node == holders[0]
        assert close(located.result.cost, expected)


@st.composite
def multigraphs(draw):
    """Few nodes, several arcs of different kinds between the same two."""
    n = draw(st.integers(2, 4))
    ids = [f"n{i}" for i in range(n)]
    arcs = draw(
        st.lists(
            st.tuples(
                st.integers(0, n - 1),
                st.integers(0, n - 1),
                st.integers(1, 4).map(float),
                st.sampled_from(KINDS),
            ).filter(lambda a: a[0] != a[1]),
            min_size=2,
            max_size=10,
        )
    )
    return Site(ids, [(ids[a], ids[b], w, kind, False) for a, b, w, kind in arcs])


def loopless_costs(site, a, b, max_hops=None):
    """Every loopless route's cost, by brute force; arcs of the same ends and kind count once."""
    best: dict[tuple[str, str, str], float] = {}
    for u, v, w, kind, _ in site.edges:
        best[(u, v, kind)] = min(w, best.get((u, v, kind), w))
    out = []

    def walk(node, seen, cost, hops):
        if node == b:
            out.append(cost)
            return
        if max_hops is not None and hops == max_hops:
            return
        for (u, v, _), w in best.items():
            if u == node and v not in seen:
                walk(v, seen | {v}, cost + w, hops + 1)

    walk(a, {a}, 0.0, 0)
    return sorted(out)


@settings(PROPERTY, max_examples=200)
@given(site=multigraphs(), k=st.integers(2, 6), hops=st.sampled_from([None, None, 2, 3]))
def test_k_best_routes_over_parallel_ways_equal_brute_force(site, k, hops):
    router = site.graph(1)
    for a, b in itertools.permutations(site.ids, 2):
        found = router.k_shortest(
            router.graph.index(a), router.graph.index(b), k, Constraints(max_hops=hops)
        )
        expected = loopless_costs(site, a, b, hops)[:k]
        assert [p.cost for p in found] == pytest.approx(expected, rel=RELATIVE)
        assert [p.cost for p in found] == sorted(p.cost for p in found)


def test_parallel_ways_of_different_kinds_are_different_routes():
    site = Site(["a", "b"], [("a", "b", 2.0, "stairs", False), ("a", "b", 5.0, "lift", False)])
    router = site.graph(1)
    routes = router.k_shortest(0, 1, 3)
    assert [r.cost for r in routes] == [2.0, 5.0]
    assert router.shortest(0, 1, Constraints(step_free=True)).cost == 5.0


@pytest.mark.parametrize(
    "body",
    [
        {"task": "route", "from": "a"},
        {"task": "route", "from": "a", "to": "b", "tag": "t"},
        {"task": "nearest", "from": "a"},
        {"task": "locate", "from": "a", "tag": "t", "budget": 0},
        {"task": "fly", "from": "a", "to": "b"},
    ],
)
def test_bad_tasks_are_refused(body):
    with pytest.raises(ValueError):  # noqa: PT011 (pydantic's ValidationError)
        AgentTask.model_validate(body)


@PROPERTY
@given(site=sites(), landmarks=st.sampled_from([0, 2]), data=st.data())
def test_a_search_within_some_nodes_equals_networkx_on_them_alone(site, landmarks, data):
    # landmarks were computed over every node: they must stay admissible with some removed
    members = data.draw(st.lists(st.sampled_from(site.ids), unique=True))
    router = site.graph(landmarks)
    graph = router.graph
    ok, alive = graph.restricted(np.array([graph.index(m) for m in members], np.int64))
    assert [i for i in site.ids if alive[graph.index(i)]] == [i for i in site.ids if i in members]
    g = site.reference().subgraph(members)
    for a, b in itertools.permutations(site.ids, 2):
        path = router.shortest(graph.index(a), graph.index(b), node_ok=ok)
        expected = nx_cost(g, a, b) if a in members and b in members else None
        assert (path is None) == (expected is None), (a, b)
        if path is not None:
            assert close(path.cost, expected)
            assert {graph.names.name(i) for i in path.nodes} <= set(members)


@PROPERTY
@given(site=sites(max_nodes=8), k=st.integers(1, 4), data=st.data())
def test_k_best_routes_within_some_nodes_pass_none_of_the_others(site, k, data):
    members = data.draw(st.lists(st.sampled_from(site.ids), unique=True, min_size=2))
    router = site.graph(2)
    graph = router.graph
    ok, _ = graph.restricted(np.array([graph.index(m) for m in members], np.int64))
    g = site.reference().subgraph(members)
    for a, b in itertools.islice(itertools.permutations(members, 2), 8):
        found = router.k_shortest(graph.index(a), graph.index(b), k, node_ok=ok)
        try:
            expected = [
                nx.path_weight(g, p, "weight")
                for p in itertools.islice(nx.shortest_simple_paths(g, a, b, "weight"), k)
            ]
        except nx.NetworkXNoPath:
            expected = []
        assert [round(p.cost, 9) for p in found] == [round(c, 9) for c in expected]
        for path in found:
            assert {graph.names.name(i) for i in path.nodes} <= set(members)


def test_an_agent_passes_over_a_node_its_reader_does_not_find():
    # a - b - c, and a - x - c cheaper; x is not found (deleted, or out of the sender's reach)
    site = Site(
        ["a", "b", "c", "x"],
        [
            ("a", "b", 2.0, "corridor", True),
            ("b", "c", 2.0, "corridor", True),
            ("a", "x", 1.0, "corridor", True),
            ("x", "c", 1.0, "corridor", True),
        ],
    )
    full = reader(site)

    def read(node_id):
        return None if node_id == "x" else full(node_id)

    task = AgentTask.model_validate({"task": "route", "from": "a", "to": "c"})
    outcome = run(task, 10, read)
    assert outcome.status == "done"
    assert outcome.result.nodes == ["a", "b", "c"]
    assert "x" not in outcome.trace
    assert outcome.visits == len(outcome.trace) == 3
    assert run(task, 10, full).result.nodes == ["a", "x", "c"]
