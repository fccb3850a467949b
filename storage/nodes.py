"""Node service: reading, writing and deleting nodes and their models.

Every write, whatever its route (POST, PUT, PATCH, one model, a network
variable, a tag moving away), ends in :func:`save`, which checks the rules,
writes the rows, bumps the revision, re-renders the cached document and
appends to the history.  Functions take the caller's session and never
commit: the request owns the transaction.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import orjson
from sqlalchemy import (
    ColumnElement,
    Row,
    Select,
    bindparam,
    delete,
    false,
    func,
    insert,
    not_,
    or_,
    select,
    update,
)
from sqlalchemy.orm import Session

from lom import access, merge_patch, rules
from lom.access import NodeRef, Principal, Reach
from lom.control import NEURON_NV_LIMIT, ControlModel, FunctionalBlock
from lom.errors import (
    Conflict,
    Duplicate,
    Forbidden,
    InUse,
    Invalid,
    Issue,
    LomError,
    NotFound,
    PreconditionFailed,
    UnresolvedReference,
)
from lom.features import Tag
from lom.lom import MODEL_PATHS, MODEL_TYPES
from lom.node import (
    SERVER_FIELDS,
    HistoryEntry,
    HistoryPage,
    NodeCreate,
    NodePage,
    NodePublic,
    NodeSummary,
)
from lom.pages import decode_cursor, decode_int_cursor, encode_cursor
from lom.types import Model
from storage import adjacency, events, orm, registry, rows, tokens
from storage.types import json_datetime, utcnow

ANY = "*"


@dataclass(frozen=True, slots=True)
class NodeFilters:
    device_type: str | None = None
    device_type_version: str | None = None
    kind: str | None = None
    site: str | None = None
    building: str | None = None
    floor: str | None = None
    room: str | None = None
    name_prefix: str | None = None
    reach: Reach | None = None
    """Only nodes with one of these id prefixes or in one of these sites (a limited token)."""


@dataclass(frozen=True, slots=True)
class Stored:
    """The few columns a write needs from the row it replaces."""

    pk: int
    id: str
    revision: int
    created_at: datetime
    document: bytes

    @property
    def etag(self) -> str:
        return etag(self.revision, self.created_at)

    def doc(self) -> dict[str, Any]:
        return dict(json.loads(self.document))


def etag(revision: int, created_at: datetime) -> str:
    """Opaque strong validator: a node deleted and made again never repeats one."""
    return f"{revision}.{int(created_at.timestamp() * 1000):x}"


# -- reads --------------------------------------------------------------------------------


def get_document(session: Session, node_id: str) -> tuple[bytes, str]:
    """The node's JSON document and its ETag, in one index probe."""
    row = session.execute(
        select(orm.Node.document, orm.Node.revision, orm.Node.created_at).where(
            orm.Node.id == node_id
        )
    ).one_or_none()
    if row is None:
        raise NotFound(f"no node {node_id!r}", loc=("id",))
    return row.document, etag(row.revision, row.created_at)


_CACHED = select(
    orm.Node.document, orm.Node.lom_offset, orm.Node.revision, orm.Node.created_at
).where(orm.Node.id == bindparam("node_id"))


def reaches(reach: Reach) -> ColumnElement[bool]:
    """Whether a node row is within ``reach``: by id prefix or by site."""
    prefixes, sites = reach
    return or_(
        false(),
        *(orm.Node.id.startswith(p, autoescape=True) for p in prefixes),
        *([orm.Node.site.in_(sites)] if sites else []),
    )


def site_of(session: Session, node_id: str) -> str | None:
    """The node's site (None: it has none, or there is no such node)."""
    return session.scalar(select(orm.Node.site).where(orm.Node.id == node_id))


def get_cached(session: Session, node_id: str) -> tuple[bytes, int, str]:
    """The cached document, where its LOM starts, and its ETag."""
    row = session.execute(_CACHED, {"node_id": node_id}).one_or_none()
    if row is None:
        raise NotFound(f"no node {node_id!r}", loc=("id",))
    return row.document, row.lom_offset, etag(row.revision, row.created_at)


def list_nodes(
    session: Session, filters: NodeFilters, *, limit: int, cursor: str | None
) -> NodePage:
    """One page of nodes ordered by id; ``next_cursor`` continues after it."""
    node = orm.Node
    query = select(
        node.id,
        node.neuron_id,
        node.name,
        node.kind,
        node.device_type,
        node.device_type_version,
        node.site,
        node.building,
        node.floor,
        node.room,
        node.x,
        node.y,
        node.z,
        node.in_service,
        node.revision,
        node.updated_at,
    )
    for column, value in (
        (node.device_type, filters.device_type),
        (node.device_type_version, filters.device_type_version),
        (node.kind, filters.kind),
        (node.site, filters.site),
        (node.building, filters.building),
        (node.floor, filters.floor),
        (node.room, filters.room),
    ):
        if value is not None:
            query = query.where(column == value)
    if filters.reach is not None:
        query = query.where(reaches(filters.reach))
    if filters.name_prefix:
        low = rows.name_key(filters.name_prefix)
        query = query.where(node.name_key >= low, node.name_key < low + "\U0010ffff")
    if cursor is not None:
        query = query.where(node.id > decode_cursor(cursor))
    found = session.execute(query.order_by(node.id).limit(limit + 1)).all()
    items = [
        NodeSummary.model_validate(
            {
                "id": r.id,
                "neuron_id": r.neuron_id,
                "name": r.name,
                "kind": r.kind,
                "device_type": r.device_type,
                "device_type_version": r.device_type_version,
                "location": {
                    "site": r.site,
                    "building": r.building,
                    "floor": r.floor,
                    "room": r.room,
                    "x": r.x,
                    "y": r.y,
                    "z": r.z,
                },
                "in_service": r.in_service,
                "revision": r.revision,
                "updated_at": r.updated_at,
            }
        )
        for r in found[:limit]
    ]
    more = len(found) > limit
    return NodePage(items=items, next_cursor=encode_cursor(items[-1].id) if more else None)


def history(session: Session, node_id: str, *, cursor: str | None, limit: int) -> HistoryPage:
    """History entries oldest first, a page at a time."""
    query = select(orm.HistoryEntry).where(orm.HistoryEntry.node_pk == pk_of(session, node_id))
    if cursor is not None:
        query = query.where(orm.HistoryEntry.revision > decode_int_cursor(cursor))
    found = session.scalars(query.order_by(orm.HistoryEntry.revision).limit(limit + 1)).all()
    entries = [
        HistoryEntry(revision=h.revision, at=h.at, model=h.model, change=h.change)
        for h in found[:limit]
    ]
    more = len(found) > limit
    last = str(entries[-1].revision) if more else None
    return HistoryPage(items=entries, next_cursor=None if last is None else encode_cursor(last))


# -- writes -------------------------------------------------------------------------------


def create_node(
    session: Session,
    data: NodeCreate,
    *,
    actor: Principal,
    keep_server_fields: bool = False,
) -> NodePublic:
    check_placement(session, actor, None, data)  # before telling whether the id is taken
    if session.scalar(select(orm.Node.pk).where(orm.Node.id == data.id)) is not None:
        raise Duplicate(f"node {data.id!r} already exists", loc=("id",))
    return save(
        session,
        None,
        instantiate(session, data),
        actor=actor,
        keep_server_fields=keep_server_fields,
    )


def replace_node(
    session: Session,
    node_id: str,
    data: NodeCreate,
    *,
    if_match: frozenset[str] | None,
    actor: Principal,
) -> NodePublic:
    stored = lock_for_write(session, node_id, if_match)
    check_precondition(stored, if_match, data.revision)
    if data.id != node_id:
        raise Invalid(f"id is {node_id!r} in the URL; a node's id never changes", loc=("id",))
    return save(session, stored, data, actor=actor)


def patch_node(
    session: Session,
    node_id: str,
    patch: dict[str, Any],
    *,
    if_match: frozenset[str] | None,
    actor: Principal,
) -> NodePublic:
    stored = lock_for_write(session, node_id, if_match)
    check_precondition(stored, if_match, patch.get("revision"))
    content = editable(stored.doc())
    merged = merge_patch.apply(content, {k: v for k, v in patch.items() if k not in SERVER_FIELDS})
    data = NodeCreate.model_validate(merged)
    if data.id != node_id:
        raise Invalid("a node's id never changes", loc=("id",))
    return save(session, stored, data, actor=actor)


def get_model(session: Session, node_id: str, path: str) -> tuple[dict[str, Any], str]:
    document, tag = get_document(session, node_id)
    return json.loads(document)["lom"][MODEL_PATHS[path]], tag


def replace_model(
    session: Session,
    node_id: str,
    path: str,
    value: Model,
    *,
    if_match: frozenset[str] | None,
    actor: Principal,
) -> tuple[dict[str, Any], str]:
    key = MODEL_PATHS[path]
    stored = lock_for_write(session, node_id, if_match)
    check_precondition(stored, if_match, None)
    content = editable(stored.doc())
    content["lom"][key] = value.model_dump(mode="json", exclude_unset=False)
    public = save(session, stored, NodeCreate.model_validate(content), actor=actor, label=key)
    return dict(public.lom.model_dump(mode="json")[key]), etag(public.revision, public.created_at)


def patch_model(
    session: Session,
    node_id: str,
    path: str,
    patch: dict[str, Any],
    *,
    if_match: frozenset[str] | None,
    actor: Principal,
) -> tuple[dict[str, Any], str]:
    key = MODEL_PATHS[path]
    stored = lock_for_write(session, node_id, if_match)
    check_precondition(stored, if_match, None)
    content = editable(stored.doc())
    merged = merge_patch.apply(content["lom"][key], patch)
    MODEL_TYPES[key].model_validate(merged)  # errors name fields relative to the patch
    content["lom"][key] = merged
    public = save(session, stored, NodeCreate.model_validate(content), actor=actor, label=key)
    return dict(public.lom.model_dump(mode="json")[key]), etag(public.revision, public.created_at)


def delete_node(
    session: Session,
    node_id: str,
    *,
    if_match: frozenset[str] | None,
    detach: bool,
    actor: Principal,
) -> None:
    stored = lock_for_write(session, node_id, if_match)
    if not reachable(session, actor, node_id):  # the route checked its path; so does this
        raise Forbidden(f"this token may not reach node {node_id!r}", loc=("id",))
    check_precondition(stored, if_match, None)
    referrers = referring_nodes(session, node_id)
    seen = reached(session, actor, referrers)
    if seen != referrers:  # detaching would write them; naming them would tell of them
        raise InUse(
            f"nodes this token does not reach point to {node_id!r}; it cannot be deleted by it",
            loc=("id",),
        )
    if referrers and not detach:
        names = ", ".join(sorted(referrers)[:10])
        raise InUse(
            f"{len(referrers)} node(s) point to {node_id!r} ({names}); "
            "delete with detach=true to remove those edges and connections too",
            loc=("id",),
        )
    for other in sorted(referrers):
        _detach(session, other, node_id, actor)
    session.execute(delete(orm.Node).where(orm.Node.pk == stored.pk))
    adjacency.bump(session, [node_id])
    events.emit(session, events.node_topic(node_id), "lom", {"node": node_id, "deleted": True})


def referring_nodes(session: Session, node_id: str) -> set[str]:
    """Ids of other nodes whose edges or connections point at ``node_id``."""
    by_edge = (
        select(orm.Node.id)
        .join(orm.Edge, orm.Edge.src_pk == orm.Node.pk)
        .where(orm.Edge.dst_id == node_id)
    )
    by_link = (
        select(orm.Node.id)
        .join(orm.Connection, orm.Connection.node_pk == orm.Node.pk)
        .where(orm.Connection.target_node == node_id)
    )
    return (set(session.scalars(by_edge)) | set(session.scalars(by_link))) - {node_id}


def _detach(session: Session, other_id: str, gone: str, actor: Principal) -> None:
    stored = lock(session, other_id)
    content = editable(stored.doc())
    lom = content["lom"]
    lom["adjacency"]["edges"] = [e for e in lom["adjacency"]["edges"] if e["to"] != gone]
    for block in rows.blocks_of(lom["control"]):
        for nv in block["network_variables"]:
            nv["connections"] = [c for c in nv["connections"] if c["node"] != gone]
    save(session, stored, NodeCreate.model_validate(content), actor=actor)


TypeFinder = Callable[[Session, str, str | None], orm.DeviceType]
"""How a write finds a node's device type: :func:`storage.registry.find_for_node`, or a
memo of it for a bulk write."""


def instantiate(
    session: Session, data: NodeCreate, *, find: TypeFinder = registry.find_for_node
) -> NodeCreate:
    """Fill what a new node leaves out from its device type's template."""
    if data.device_type is None:
        return data
    dt = find(session, data.device_type, data.device_type_version)
    given = data.lom.model_fields_set if "lom" in data.model_fields_set else set()
    template = dt.template
    lom = data.lom.model_copy(
        update={
            key: MODEL_TYPES[key].model_validate(template[key])
            for key in ("performance", "control", "localisation")
            if key not in given and key in template
        }
    )
    update: dict[str, Any] = {"lom": lom, "device_type_version": dt.version}
    if data.kind is None and dt.node_kind is not None:
        update["kind"] = dt.node_kind
    return data.model_copy(update=update)


def save(
    session: Session,
    stored: Stored | None,
    data: NodeCreate,
    *,
    actor: Principal,
    label: str | None = None,
    keep_server_fields: bool = False,
) -> NodePublic:
    """Write ``data`` as the node's new state (``stored`` is None for a new node).

    ``actor`` is whoever causes the write: the request's caller, also when
    the node is written on its behalf (a value delivered along a connection,
    a tag leaving its holder, an edge detached), or :data:`SYSTEM`.  A
    limited actor writes only nodes it reaches and points edges and new
    connections only at nodes it reaches.
    """
    now = utcnow()
    old = stored.doc() if stored is not None else None
    check_placement(session, actor, old, data)
    if (
        old is not None
        and data.device_type == old["device_type"]
        and data.device_type_version is None
    ):
        data = data.model_copy(update={"device_type_version": old["device_type_version"]})
    data, nv_limit = pin_device_type(session, data)
    rules.check_node(data, nv_limit=nv_limit)
    check_unique(session, data, own_pk=stored.pk if stored else None, actor=actor)
    check_references(session, data, actor=actor, old=old)
    data, sighted = stamp(old, data, now)
    if stored is not None:
        _check_incoming_connections(session, data, actor)
    release_tags(
        session,
        [t.tag for t in data.lom.dynamic_features.tags],
        own_pks=[stored.pk] if stored else [],
        actor=actor,
    )

    if stored is None:
        revision = data.revision if keep_server_fields and data.revision else 1
        created = data.created_at if keep_server_fields and data.created_at else now
        updated = data.updated_at if keep_server_fields and data.updated_at else now
    else:
        revision, created, updated = stored.revision + 1, stored.created_at, now
    public = NodePublic.model_validate(
        {
            **data.model_dump(exclude=set(SERVER_FIELDS)),
            "revision": revision,
            "created_at": created,
            "updated_at": updated,
        }
    )
    document, lom_offset = rows.render(public)
    columns = rows.node_columns(data)
    if stored is None:
        pk = session.execute(
            insert(orm.Node).returning(orm.Node.pk),
            [
                {
                    **columns,
                    "revision": revision,
                    "created_at": created,
                    "updated_at": updated,
                    "document": document,
                    "lom_offset": lom_offset,
                }
            ],
        ).scalar_one()
        changed = set(rows.CHILD_MODELS)
        change = editable(orjson.loads(document))
    else:
        pk = stored.pk
        done = session.execute(
            update(orm.Node)
            .where(orm.Node.pk == pk, orm.Node.revision == stored.revision)
            .values(
                **columns,
                revision=revision,
                updated_at=updated,
                document=document,
                lom_offset=lom_offset,
            )
            .execution_options(synchronize_session=False)
        )
        if done.rowcount != 1:  # type: ignore[attr-defined]
            raise PreconditionFailed(f"node {data.id!r} changed while this request ran")
        changed, change = changes(stored, document, old)
    write_children(session, data, pk, changed, replace=stored is not None)
    if moves_graph(old, data, changed):
        adjacency.bump(session, [data.id])
    if sighted:
        session.execute(insert(orm.Sighting), rows.sighting_rows(data.id, sighted, now))
    session.execute(
        insert(orm.HistoryEntry),
        [
            {
                "node_pk": pk,
                "revision": revision,
                "at": now,
                "model": label or label_of(change),
                "change": change,
            }
        ],
    )
    announce(
        session,
        data.id,
        revision=revision,
        created_at=created,
        model=label or label_of(change),
        created=stored is None,
    )
    return public


def announce(
    session: Session,
    node_id: str,
    *,
    revision: int,
    created_at: datetime,
    model: str,
    created: bool,
) -> None:
    """Tell the node's subscribers it was written (when the transaction commits)."""
    events.emit(
        session,
        events.node_topic(node_id),
        "lom",
        {
            "node": node_id,
            "revision": revision,
            "etag": etag(revision, created_at),
            "model": model,
            "created": created,
        },
    )


def moves_graph(old: dict[str, Any] | None, data: NodeCreate, changed: Iterable[str]) -> bool:
    """Whether writing ``data`` over ``old`` (its models in ``changed`` differing) changes the
    route graph: its edges, whether it is in service, or its site, which decides whose reach
    it is in.  A new node (``old`` None, every model changed) is a new place to route to."""
    if "adjacency" in changed or old is None:
        return True
    service_moved = old.get("in_service", True) != data.in_service
    return service_moved or (old.get("location") or {}).get("site") != data.location.site


def changes(
    stored: Stored, document: bytes, old: dict[str, Any] | None = None
) -> tuple[set[str], dict[str, Any]]:
    """What writing ``document`` over ``stored`` changes: the models with child rows that
    differ, and the merge patch of the editable fields.

    ``old`` is ``stored``'s document parsed, if the caller has it.  A LOM
    rendered to the same bytes is the same LOM, so a node written again as
    it stands costs no comparison of its models.
    """
    old = old if old is not None else stored.doc()
    new = orjson.loads(document)
    if rows.lom_slice(stored.document, rows.lom_offset(stored.document)) == rows.lom_slice(
        document, rows.lom_offset(document)
    ):
        top = merge_patch.diff(
            {k: v for k, v in editable(old).items() if k != "lom"},
            {k: v for k, v in editable(new).items() if k != "lom"},
        )
        return set(), top
    changed = {m for m in rows.CHILD_MODELS if not merge_patch.same(old["lom"][m], new["lom"][m])}
    return changed, merge_patch.diff(editable(old), editable(new))


def write_children(
    session: Session, data: NodeCreate, pk: int, changed: Iterable[str], *, replace: bool
) -> None:
    """Write the child rows of the models in ``changed`` (deleting the old ones first)."""
    changed = set(changed)
    if replace:
        rows.delete_children(session, {model: [pk] for model in changed})
    new = rows.child_rows(data, pk)
    for table in rows.CHILD_ORDER:
        if rows.MODEL_OF[table] in changed:
            rows.insert_rows(session, table, new[table])


# -- reach ----------------------------------------------------------------------------------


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


# -- rules that need other nodes ----------------------------------------------------------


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


def existing_ids(session: Session, node_ids: Iterable[str], *, share: bool = False) -> set[str]:
    """Which of ``node_ids`` are stored nodes.

    With ``share`` their rows are locked FOR SHARE until the transaction
    ends, so a node this write points at cannot be deleted, or have its
    variables changed, before it commits (PostgreSQL; SQLite's writers take
    turns anyway).
    """
    found: set[str] = set()
    for chunk in rows.chunks(sorted(set(node_ids))):
        query = select(orm.Node.id).where(orm.Node.id.in_(chunk)).order_by(orm.Node.id)
        if share:
            query = query.with_for_update(read=True)
        found.update(session.scalars(query))
    return found


def variable_kinds(
    session: Session, node_ids: Iterable[str]
) -> dict[tuple[str, str], tuple[str, str]]:
    """(node id, variable) -> (direction, type) for every variable of those stored nodes."""
    out: dict[tuple[str, str], tuple[str, str]] = {}
    for chunk in rows.chunks(sorted(set(node_ids))):
        found = session.execute(
            select(
                orm.Node.id,
                orm.NetworkVariable.name,
                orm.NetworkVariable.direction,
                orm.NetworkVariable.type,
            )
            .join(orm.Node, orm.Node.pk == orm.NetworkVariable.node_pk)
            .where(orm.Node.id.in_(chunk))
        )
        out.update({(n, v): (d, t) for n, v, d, t in found})
    return out


def _check_incoming_connections(session: Session, data: NodeCreate, actor: Principal) -> None:
    """Variables other nodes feed must keep their name, direction and type."""
    mine = {(data.id, nv.name): (nv.direction, nv.type) for nv in data.lom.control.variables()}
    for source, target, name, source_type in incoming_connections(session, [data.id]):
        if misfits(mine.get((target, name)), source_type):
            who = repr(source) if reached(session, actor, {source}) else "another node"
            raise in_use(who, target, name, source_type)


def incoming_connections(
    session: Session, node_ids: Iterable[str]
) -> list[tuple[str, str, str, str]]:
    """(source node, target node, target variable, source type) of every connection that
    another node has into one of ``node_ids``."""
    out: list[tuple[str, str, str, str]] = []
    for chunk in rows.chunks(sorted(set(node_ids))):
        out += [
            (source, target, name, source_type)
            for source, target, name, source_type in session.execute(
                select(
                    orm.Node.id,
                    orm.Connection.target_node,
                    orm.Connection.target_nv,
                    orm.NetworkVariable.type,
                )
                .join(
                    orm.NetworkVariable,
                    (orm.NetworkVariable.node_pk == orm.Connection.node_pk)
                    & (orm.NetworkVariable.name == orm.Connection.source_nv),
                )
                .join(orm.Node, orm.Node.pk == orm.Connection.node_pk)
                .where(
                    orm.Connection.target_node.in_(chunk), orm.Node.id != orm.Connection.target_node
                )
            )
        ]
    return out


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


def release_tags(
    session: Session, tags: list[str], *, own_pks: Sequence[int], actor: Principal
) -> None:
    """Tags entering the domains of nodes being written leave their other holders.

    ``own_pks`` are the stored nodes being written (none for new ones): what
    they hold now is theirs to rewrite, so they are not holders to release from.

    A limited actor takes a tag only from a holder it reaches: one held
    elsewhere is refused without naming where.
    """
    leaving: dict[str, set[str]] = {}
    for chunk in rows.chunks(tags):
        for holder, tag in session.execute(
            select(orm.Node.id, orm.Tag.tag)
            .join(orm.Node, orm.Node.pk == orm.Tag.node_pk)
            .where(orm.Tag.tag.in_(chunk), orm.Tag.node_pk.not_in(own_pks))
        ):
            leaving.setdefault(holder, set()).add(tag)
    beyond = set(leaving) - reached(session, actor, set(leaving))
    if beyond:
        held = {t for h in beyond for t in leaving[h]}
        issues = [
            Issue(
                ("lom", "dynamic_features", "tags", i, "tag"),
                f"tag {t!r} is in the domain of a node this token does not reach",
            )
            for i, t in enumerate(tags)
            if t in held
        ]
        raise Forbidden(issues[0].message, issues=issues)
    for holder, gone in sorted(leaving.items()):
        stored = lock(session, holder)
        content = editable(stored.doc())
        dyn = content["lom"]["dynamic_features"]
        dyn["tags"] = [t for t in dyn["tags"] if t["tag"] not in gone]
        try:
            save(
                session,
                stored,
                NodeCreate.model_validate(content),
                actor=actor,
                label="dynamic_features",
            )
        except LomError as exc:
            # the holder's own state is at fault, not this request's fields: say whose
            raise Conflict(
                f"tag {sorted(gone)[0]!r} cannot leave {holder!r}: {exc.message}",
                loc=("lom", "dynamic_features", "tags"),
            ) from exc


def pin_device_type(
    session: Session, data: NodeCreate, *, find: TypeFinder = registry.find_for_node
) -> tuple[NodeCreate, int]:
    """``data`` with its device-type version resolved, and the NV limit that type sets."""
    if data.device_type is None:
        return data, NEURON_NV_LIMIT
    dt = find(session, data.device_type, data.device_type_version)
    return data.model_copy(update={"device_type_version": dt.version}), dt.max_network_variables


def stamp(
    old: dict[str, Any] | None, data: NodeCreate, now: datetime
) -> tuple[NodeCreate, list[Tag]]:
    """Time-stamp variables whose value changed and tags that were seen; list the sightings.

    ``data`` itself is left as it was: what is stamped is copied, and only
    that (its block, control model and LOM along with it), so a node written
    again as it stands copies nothing.
    """
    old_nvs: dict[str, dict[str, Any]] = {}
    old_tags: dict[str, dict[str, Any]] = {}
    if old is not None:
        for block in rows.blocks_of(old["lom"]["control"]):
            for nv in block["network_variables"]:
                old_nvs[nv["name"]] = nv
        old_tags = {t["tag"]: t for t in old["lom"]["dynamic_features"]["tags"]}
    changed: set[str] = set()  # variables, by name (unique in a node)
    for nv in data.lom.control.variables():
        before = old_nvs.get(nv.name)
        if before is None or (
            nv.updated_at is not None and _iso(nv.updated_at) != before["updated_at"]
        ):
            continue
        if not merge_patch.same(before["value"], nv.value):
            changed.add(nv.name)
    seen: set[str] = set()  # tags, by tag
    seen_now: set[str] = set()  # of those, the ones seen now
    for tag in data.lom.dynamic_features.tags:
        before = old_tags.get(tag.tag)
        if before is None:
            seen.add(tag.tag)
            if tag.last_seen is None:
                seen_now.add(tag.tag)
        elif _iso(tag.last_seen) != before["last_seen"]:
            seen.add(tag.tag)
        elif tag.reader != before["reader"]:
            seen.add(tag.tag)
            seen_now.add(tag.tag)
    lom = data.lom
    if changed:
        lom = lom.model_copy(update={"control": _stamped_control(lom.control, changed, now)})
    if seen_now:
        dynamic = lom.dynamic_features
        tags = [
            t.model_copy(update={"last_seen": now}) if t.tag in seen_now else t
            for t in dynamic.tags
        ]
        lom = lom.model_copy(update={"dynamic_features": dynamic.model_copy(update={"tags": tags})})
    if lom is not data.lom:
        data = data.model_copy(update={"lom": lom})
    return data, [t for t in lom.dynamic_features.tags if t.tag in seen]


def _stamped_control(control: ControlModel, names: set[str], now: datetime) -> ControlModel:
    """``control`` with the variables named in ``names`` updated ``now``."""

    def stamped(block: FunctionalBlock) -> FunctionalBlock:
        if not any(nv.name in names for nv in block.network_variables):
            return block
        variables = [
            nv.model_copy(update={"updated_at": now}) if nv.name in names else nv
            for nv in block.network_variables
        ]
        return block.model_copy(update={"network_variables": variables})

    node_object = stamped(control.node_object) if control.node_object else None
    return control.model_copy(
        update={"node_object": node_object, "blocks": [stamped(b) for b in control.blocks]}
    )


def _iso(value: datetime | None) -> str | None:
    return None if value is None else json_datetime(value)


def lock_for_write(session: Session, node_id: str, if_match: frozenset[str] | None) -> Stored:
    """Lock the node a request writes; with If-Match, a missing node fails the precondition."""
    try:
        stored = lock(session, node_id)
    except NotFound:
        if if_match is None:
            raise
        raise PreconditionFailed(
            f"If-Match was given but there is no node {node_id!r}", loc=("If-Match",), part="header"
        ) from None
    return stored


def find(session: Session, node_id: str) -> Stored:
    """The node's row (not locked)."""
    return _stored(session, node_id)


def pk_of(session: Session, node_id: str) -> int:
    """The node's primary key alone: for callers that need no document."""
    pk = session.scalar(select(orm.Node.pk).where(orm.Node.id == node_id))
    if pk is None:
        raise NotFound(f"no node {node_id!r}", loc=("id",))
    return int(pk)


def lock(session: Session, node_id: str) -> Stored:
    """The node's row, locked FOR UPDATE until the transaction ends."""
    return _stored(session, node_id, for_update=True)


def lock_many(session: Session, node_ids: Iterable[str]) -> dict[str, Stored]:
    """The rows of those of ``node_ids`` that exist, by id, each locked FOR UPDATE.

    They are locked in id order, as every writer of several nodes does, so two
    such writers wait for each other instead of deadlocking.
    """
    found: dict[str, Stored] = {}
    for chunk in rows.chunks(sorted(set(node_ids))):
        query = (
            _select_stored().where(orm.Node.id.in_(chunk)).order_by(orm.Node.id).with_for_update()
        )
        found.update((row.id, _as_stored(row)) for row in session.execute(query))
    return found


def _select_stored() -> Select[int, str, int, datetime, bytes]:
    return select(
        orm.Node.pk, orm.Node.id, orm.Node.revision, orm.Node.created_at, orm.Node.document
    )


def _stored(session: Session, node_id: str, *, for_update: bool = False) -> Stored:
    query = _select_stored().where(orm.Node.id == node_id)
    row = session.execute(query.with_for_update() if for_update else query).one_or_none()
    if row is None:
        raise NotFound(f"no node {node_id!r}", loc=("id",))
    return _as_stored(row)


def _as_stored(row: Row[int, str, int, datetime, bytes]) -> Stored:
    return Stored(row.pk, row.id, row.revision, row.created_at, row.document)


def check_precondition(stored: Stored, if_match: frozenset[str] | None, body_revision: Any) -> None:
    if if_match is not None and ANY not in if_match and stored.etag not in if_match:
        raise PreconditionFailed(
            f'If-Match does not match the node\'s current ETag "{stored.etag}"',
            loc=("If-Match",),
            part="header",
        )
    if body_revision is not None and (
        isinstance(body_revision, bool) or not isinstance(body_revision, int)
    ):
        raise Invalid("revision must be an integer", loc=("revision",))
    if body_revision is not None and body_revision != stored.revision:
        raise PreconditionFailed(
            f"revision {body_revision} is stale; the node is at revision {stored.revision}",
            loc=("revision",),
        )


def editable(doc: dict[str, Any] | None) -> dict[str, Any]:
    assert doc is not None
    return {k: v for k, v in doc.items() if k not in SERVER_FIELDS}


def label_of(change: dict[str, Any]) -> str:
    """The history label of a change: the one model it touches, or ``node``."""
    lom = change.get("lom")
    top = set(change) - {"lom"}
    if not top and isinstance(lom, dict) and len(lom) == 1:
        return str(next(iter(lom)))
    return "node"


def count(session: Session) -> int:
    return int(session.scalar(select(func.count()).select_from(orm.Node)) or 0)
