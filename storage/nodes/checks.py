"""The rules a write checks against other nodes: reach, uniqueness, references, and the
variables other nodes feed."""

from __future__ import annotations

from typing import Any

from sqlalchemy import (
    not_,
    select,
)
from sqlalchemy.orm import Session

from lom import access, rules
from lom.access import NodeRef, Principal
from lom.errors import (
    Duplicate,
    Forbidden,
    InUse,
    Issue,
    UnresolvedReference,
)
from lom.node import (
    NodeCreate,
)
from storage import orm, registry, tokens
from storage.nodes import rows
from storage.nodes.reads import existing_ids, incoming_connections, reaches, variable_kinds
from storage.types import utcnow


def check_placement(
    session: Session, actor: Principal, old: dict[str, Any] | None, data: NodeCreate
) -> None:
    """A limited actor writes only a node it reaches, and places one only where it may.

    ``old`` is the stored document (None: the node is new).  The node must be
    within reach as it was; made, or moved to another site (a ``location``
    of null included), it must land where :func:`lom.access.may_place` says.
    """
    if not actor.limited:
        return
    site = data.location.site
    if old is not None:
        was = NodeRef(data.id, (old.get("location") or {}).get("site"))
        if not access.allows(actor, access.Act.write, was):
            raise Forbidden(f"this token may not reach node {data.id!r}", loc=("id",))
        if was.site == site:
            return
    target = NodeRef(data.id, site)
    loc = ("id",) if old is None else ("location", "site")
    if not access.allows(actor, access.Act.write, target):
        raise Forbidden(f"this token may not reach node {data.id!r}", loc=loc)
    prefixes, sites = tokens.claimed(session, utcnow())
    held = site is not None and site not in actor.sites
    held = held and _site_held(session, actor, str(site), data.id)
    moving = old is not None
    # one message for every reason: which prefixes and sites are whose stays unsaid
    where = f" in site {site!r}" if site is not None else ""
    refused = f"this token may not place node {data.id!r}{where}: another tenant's"
    if not access.may_place(actor, target, (prefixes, ()), moving=moving, site_held=False):
        raise Forbidden(refused, loc=("id",))
    if not access.may_place(actor, target, ((), sites), moving=moving, site_held=held):
        raise Forbidden(refused, loc=("location", "site"))


def _site_held(session: Session, actor: Principal, site: str, node_id: str) -> bool:
    """Whether ``site`` holds a node (but ``node_id``) that ``actor`` does not reach by id."""
    others = select(orm.Node.pk).where(
        orm.Node.site == site,
        orm.Node.id != node_id,
        not_(reaches((actor.node_prefixes, ()))),
    )
    return session.scalar(select(others.exists())) is True


def reachable(session: Session, actor: Principal, node_id: str) -> bool:
    """Whether ``actor`` reaches node ``node_id``, by its id or by its stored site."""
    return node_id in reached(session, actor, {node_id})


def reached(session: Session, actor: Principal, node_ids: set[str]) -> set[str]:
    """Which of ``node_ids`` ``actor`` reaches (all of them, unlimited: no query).

    A limited actor with sites costs one query however many of the ids exist,
    so a missing id and one outside reach take the same work."""
    if not actor.limited:
        return node_ids
    out = {n for n in node_ids if actor.by_prefix(n)}
    if actor.sites:
        for chunk in rows.chunks(sorted(node_ids - out)):
            found = session.execute(
                select(orm.Node.id, orm.Node.site).where(orm.Node.id.in_(chunk))
            )
            out.update(
                n for n, site in found if access.allows(actor, access.Act.write, NodeRef(n, site))
            )
    return out


def _kept(old: dict[str, Any] | None) -> tuple[list[dict[str, Any]], set[tuple[str, str, str]]]:
    """The stored node's edges (as documents) and connections (source, node, variable)."""
    if old is None:
        return [], set()
    links = {
        (nv["name"], c["node"], c["nv"])
        for block in rows.blocks_of(old["lom"]["control"])
        for nv in block["network_variables"]
        for c in nv["connections"]
    }
    return list(old["lom"]["adjacency"]["edges"]), links


def check_unique(
    session: Session, data: NodeCreate, *, own_pk: int | None, actor: Principal
) -> None:
    """Neuron ids and static-feature guids are unique across the server.

    The holder is named only to an actor that reaches it: to a limited one a
    value taken elsewhere is just taken.
    """
    if data.neuron_id is not None:
        holder = session.scalar(
            select(orm.Node.id).where(
                orm.Node.neuron_id == data.neuron_id, _not_pk(orm.Node.pk, own_pk)
            )
        )
        if holder is not None:
            whose = f" belongs to {holder!r}" if reached(session, actor, {holder}) else " is taken"
            raise Duplicate(f"neuron id {data.neuron_id}{whose}", loc=("neuron_id",))
    guids = [f.guid for f in data.lom.static_features.features]
    if guids:
        taken = dict(
            session.execute(
                select(orm.StaticFeature.guid, orm.Node.id)
                .join(orm.Node, orm.Node.pk == orm.StaticFeature.node_pk)
                .where(
                    orm.StaticFeature.guid.in_(guids), _not_pk(orm.StaticFeature.node_pk, own_pk)
                )
            ).all()
        )
        shown = reached(session, actor, set(taken.values()))
        issues = [
            Issue(
                ("lom", "static_features", "features", i, "guid"),
                f"guid {g!r} belongs to a feature of {taken[g]!r}"
                if taken[g] in shown
                else f"guid {g!r} is taken",
            )
            for i, g in enumerate(guids)
            if g in taken
        ]
        if issues:
            raise Duplicate(issues[0].message, issues=issues)


def _not_pk(column: Any, pk: int | None) -> Any:
    return column != pk if pk is not None else column.is_not(None)


def check_references(
    session: Session,
    data: NodeCreate,
    *,
    actor: Principal,
    old: dict[str, Any] | None,
) -> None:
    """Edges and connections lead to nodes (and variables) that exist; perf:// resolves.

    For a limited ``actor`` a node it does not reach is as good as missing,
    with the same message, unless the edge or connection is one the node
    already had (someone who reached both ends made it): a tenant can
    neither wire into another's devices nor lay edges into another's routes.
    """
    issues: list[Issue] = []
    links = list(rules.connections(data))
    others = {t.node for _, _, t, _ in links if t.node != data.id}
    known = existing_ids(session, {e.to for e in data.lom.adjacency.edges} | others, share=True)
    kept_edges, kept_links = _kept(old)
    targets = {e.to for e in data.lom.adjacency.edges} | others
    hidden = known - reached(session, actor, targets)  # missing or not: one query
    for i, edge in enumerate(data.lom.adjacency.edges):
        hide = edge.to in hidden and edge.model_dump(mode="json") not in kept_edges
        if edge.to not in known or hide:
            issues.append(Issue(("lom", "adjacency", "edges", i, "to"), f"no node {edge.to!r}"))
    variables = variable_kinds(session, others)
    variables.update(
        {(data.id, nv.name): (nv.direction, nv.type) for nv in data.lom.control.variables()}
    )
    for loc, source, target, source_type in links:
        if target.node in hidden and (source, target.node, target.nv) not in kept_links:
            issues.append(Issue((*loc, "node"), f"no node {target.node!r}"))
            continue
        issue = rules.connection_issue(
            loc,
            target,
            source_type,
            variables.get((target.node, target.nv)),
            node_known=target.node == data.id or target.node in known,
        )
        if issue is not None and target.node in hidden:  # kept, but its variable changed type
            issue = Issue(
                issue.loc,
                f"the connection to {target.node}/{target.nv} no longer fits {source}: "
                "keep its type or remove the connection",
            )
        if issue is not None:
            issues.append(issue)
    if issues:
        raise UnresolvedReference(issues[0].message, issues=issues)
    reference = data.lom.performance.reference
    if reference is not None:
        registry.check_reference(session, reference, loc=("lom", "performance"))


def check_incoming(session: Session, data: NodeCreate, actor: Principal) -> None:
    """Variables other nodes feed must keep their name, direction and type."""
    mine = {(data.id, nv.name): (nv.direction, nv.type) for nv in data.lom.control.variables()}
    for source, target, name, source_type in incoming_connections(session, [data.id]):
        if misfits(mine.get((target, name)), source_type):
            who = repr(source) if reached(session, actor, {source}) else "another node"
            raise in_use(who, target, name, source_type)


def misfits(target: tuple[str, str] | None, source_type: str) -> bool:
    """Whether a connection from a ``source_type`` output no longer fits the variable it feeds,
    given that variable's (direction, type), or None if it is gone."""
    return target is None or target != ("in", source_type)


def in_use(who: str, target: str, name: str, source_type: str) -> InUse:
    return InUse(
        f"{who} is connected to {target}/{name} ({source_type} input); "
        "remove that connection first",
        loc=("lom", "control"),
    )
