"""Route requests: search the in-memory graph, then dress the answer from the database.

The search holds the graph's lock only while it runs; names, floors and
edge labels are read afterwards, for the route's own nodes only.  A
limited caller's search runs over the nodes it reaches alone.  Every
search a request makes (the k best, and those that explain a missing
route) spends from the request's one budget.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from lom.access import Reach
from lom.adjacency import EDGE_KINDS
from lom.errors import Invalid, Issue, NoRoute, NotFound
from lom.routing.answers import Route, RouteAnswer, RouteLeg, walk
from lom.routing.budget import Budget
from lom.routing.graph import Arc
from lom.routing.search import Constraints, Router
from lom.routing.steps import Place
from storage import orm
from storage.runtime import route_graph
from storage.runtime.route_graph import RouteGraph, Usable


@dataclass(frozen=True, slots=True)
class Found:
    """A search's result in node ids, ready to be dressed."""

    paths: list[tuple[list[str], list[tuple[Arc, str, str, str]], float]]
    """Per route: node ids, (arc, start id, end id, owner id) per leg, cost."""
    revision: int


def route(
    session: Session,
    graphs: RouteGraph,
    start: str,
    end: str,
    constraints: Constraints,
    *,
    k: int = 1,
    reach: Reach | None = None,
    budget: Budget | None = None,
) -> RouteAnswer:
    """The ``k`` least-difficulty routes from ``start`` to ``end``, best first; exact.

    With a ``reach`` (a limited caller's), only the nodes within it are
    searched: the others are as absent, so a route through them is not found
    and no answer (nor the reason there is none) names them.  Over its
    ``budget`` (none: unlimited) the search raises the budget's error.
    """
    found = search(session, graphs, start, end, constraints, k=k, reach=reach, budget=budget)
    routes = dress(session, found)
    return RouteAnswer(
        **routes[0].model_dump(),
        alternatives=routes[1:],
        adjacency_revision=found.revision,
        limited_to_reach=reach is not None,
    )


def search(
    session: Session,
    graphs: RouteGraph,
    start: str,
    end: str,
    constraints: Constraints,
    *,
    k: int = 1,
    reach: Reach | None = None,
    budget: Budget | None = None,
) -> Found:
    spend = budget or Budget.unlimited()
    sited = graphs.in_sites(session, reach)  # before the lock: searches wait on it
    with graphs.routing(session, spend) as router:
        graph = router.graph
        check_kinds(router, constraints.avoid, limited=reach is not None)
        s, t = graph.index(start), graph.index(end)
        missing = [
            Issue((where,), f"no node {node!r}")
            for where, node, i in (("from", start, s), ("to", end, t))
            if i is None
        ]
        if missing:
            raise NotFound(missing[0].message, issues=missing)
        assert s is not None
        assert t is not None
        within = route_graph.usable(graph, reach, sited)
        ok = within.ok if within.limited else None  # None: the graph's own, as ever
        paths = router.k_shortest(s, t, k, constraints, node_ok=ok, budget=spend) if k > 1 else []
        if (
            k == 1
            and (best := router.shortest(s, t, constraints, node_ok=ok, budget=spend)) is not None
        ):
            paths = [best]
        if not paths:
            raise explain(router, s, t, start, end, constraints, within, spend)
        out = []
        for path in paths:
            legs = []
            for slot in path.arcs:
                arc = graph.arc(slot)
                legs.append(
                    (
                        arc,
                        graph.names.name(arc.src),
                        graph.names.name(arc.dst),
                        graph.names.name(arc.owner),
                    )
                )
            out.append(([graph.names.name(i) for i in path.nodes], legs, path.cost))
        return Found(paths=out, revision=graphs.revision)


def check_kinds(router: Router, kinds: frozenset[str], *, limited: bool) -> None:
    """Refuse an edge kind no edge has, naming those there are; a limited caller, never.

    Whether some edge has a kind would tell a limited caller of edges outside
    its reach (another tenant's custom kinds), so for it every well-formed
    kind is accepted: avoiding a kind no edge within its reach has avoids
    nothing, exactly as avoiding one no edge has at all.
    """
    if limited:
        return
    unknown = sorted(k for k in kinds if k not in EDGE_KINDS and not router.graph.known_kind(k))
    if unknown:
        known = sorted(set(EDGE_KINDS) | set(router.graph.kinds))
        raise Invalid(
            f"unknown edge kind {unknown[0]!r}; known kinds: {', '.join(known)}", loc=("avoid",)
        )


def explain(
    router: Router,
    s: int,
    t: int,
    start: str,
    end: str,
    constraints: Constraints,
    within: Usable,
    budget: Budget | None = None,
) -> NoRoute:
    """Why there is no route: which constraint (or which closed node) cut it off.

    Every search here sees only ``within``: for a limited caller, a node
    outside its reach is as absent, never named, never counted.
    """
    graph = router.graph
    ok, alive = within.ok, within.alive
    nothing = NoRoute(
        f"no route from {start} to {end} at all: nothing connects them this way",
        extra={"cut_off_by": []},
    )
    for node, name in ((s, start), (t, end)):
        if not alive[node]:  # outside the reach since it was checked: as absent
            return nothing
        if not ok[node]:
            return NoRoute(
                f"{name} is out of service",
                loc=("from" if node == s else "to",),
                extra={"cut_off_by": ["out_of_service"], "out_of_service": [name]},
            )
    free = router.shortest(s, t, Constraints(), node_ok=alive, budget=budget)
    if free is None:
        return nothing
    closed = [graph.names.name(i) for i in free.nodes if not ok[i]]
    if router.shortest(s, t, Constraints(), node_ok=ok, budget=budget) is None:
        return NoRoute(
            f"every route from {start} to {end} passes a node out of service "
            f"(the best one passes {', '.join(closed)})",
            extra={"cut_off_by": ["out_of_service"], "out_of_service": closed},
        )
    active = constraints.active()
    cutting = [
        c
        for c in active
        if router.shortest(s, t, constraints.relaxed(c), node_ok=ok, budget=budget) is not None
    ]
    names = cutting or active
    said = {
        "step_free": "is step-free",
        "avoid": f"avoids {' and '.join(sorted(constraints.avoid))}",
        "max_hops": f"has at most {constraints.max_hops} hops",
    }
    how = " and ".join(said[c] for c in names)
    if len(names) == 1:
        then = "without it there is one"
    elif cutting:
        then = "dropping any one of these finds one"
    else:
        then = "only dropping them all finds one"
    extra: dict[str, object] = {"cut_off_by": names}
    opened = router.shortest(s, t, constraints, node_ok=alive, budget=budget)
    if opened is not None:  # the constraints leave a way, but through closed nodes
        shut = [graph.names.name(i) for i in opened.nodes if not ok[i]]
        extra = {"cut_off_by": [*names, "out_of_service"], "out_of_service": shut}
        then += f"; so would reopening {', '.join(shut)}"
    return NoRoute(
        f"no route from {start} to {end} {how}; {then}",
        issues=[Issue((c,), f"no route {said[c]}") for c in names],
        extra=extra,
    )


def dress(session: Session, found: Found) -> list[Route]:
    """Routes with names, floors and labels read from the database."""
    node_ids = sorted({n for nodes, _, _ in found.paths for n in nodes})
    places = {
        row.id: Place(row.id, row.name, row.floor)
        for row in session.execute(
            select(orm.Node.id, orm.Node.name, orm.Node.floor).where(orm.Node.id.in_(node_ids))
        )
    }
    owners = sorted({owner for _, legs, _ in found.paths for *_, owner in legs})
    # read after the search let go of the graph: an edit in between may have
    # moved the edge, so a label counts only if the edge still has the arc's ends
    labels = {
        (owner, position, dst, kind): label
        for owner, position, dst, kind, label in session.execute(
            select(orm.Node.id, orm.Edge.position, orm.Edge.dst_id, orm.Edge.kind, orm.Edge.label)
            .join(orm.Node, orm.Node.pk == orm.Edge.src_pk)
            .where(orm.Node.id.in_(owners))
        )
    }
    return [_route(nodes, legs, places, labels) for nodes, legs, _ in found.paths]


def _route(
    nodes: Sequence[str],
    legs: Sequence[tuple[Arc, str, str, str]],
    places: dict[str, Place],
    labels: dict[tuple[str, int, str, str], str | None],
) -> Route:
    out_legs = []
    for arc, a, b, owner in legs:
        declared_to = b if owner == a else a  # a mirror arc walks its edge backwards
        out_legs.append(
            RouteLeg(
                start=a,
                end=b,
                kind=arc.kind,
                difficulty=arc.difficulty,
                step_free=arc.step_free,
                label=labels.get((owner, arc.position, declared_to, arc.kind)),
                declared_by=owner,
            )
        )
    return walk(
        [places.get(n) or Place(n, n) for n in nodes], out_legs, [arc.mirror for arc, *_ in legs]
    )
