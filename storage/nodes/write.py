"""The write pipeline: every write of a node, whatever its route, ends in :func:`save`.

:func:`save` checks the rules, stamps what changed, writes the rows, bumps
the revision, re-renders the cached document, appends to the history and
announces the write, each a named step below.  Functions take the caller's
session and never commit: the request owns the transaction.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from datetime import datetime
from typing import Any

import orjson
from sqlalchemy import (
    insert,
    select,
    update,
)
from sqlalchemy.orm import Session

from lom import merge_patch, rules
from lom.access import Principal
from lom.control import NEURON_NV_LIMIT, ControlModel, FunctionalBlock
from lom.errors import (
    Conflict,
    Forbidden,
    Issue,
    LomError,
    PreconditionFailed,
)
from lom.features import Tag
from lom.lom import MODEL_TYPES
from lom.node import (
    SERVER_FIELDS,
    NodeCreate,
    NodePublic,
)
from storage import events, orm, registry
from storage.nodes import adjacency, rows
from storage.nodes.checks import (
    check_incoming,
    check_placement,
    check_references,
    check_unique,
    reached,
)
from storage.nodes.stored import Stored, editable, etag, lock
from storage.types import json_datetime, utcnow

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
    data = checked(session, stored, old, data, actor=actor)
    data, sighted = stamp(old, data, now)
    release_tags(
        session,
        [t.tag for t in data.lom.dynamic_features.tags],
        own_pks=[stored.pk] if stored else [],
        actor=actor,
    )
    public = _public(stored, data, now, keep_server_fields=keep_server_fields)
    document, lom_offset = rows.render(public)
    pk, changed, change = _write_row(session, stored, old, data, public, document, lom_offset)
    write_children(session, data, pk, changed, replace=stored is not None)
    if moves_graph(old, data, changed):
        adjacency.bump(session, [data.id])
    if sighted:
        session.execute(insert(orm.Sighting), rows.sighting_rows(data.id, sighted, now))
    model = label or label_of(change)
    session.execute(
        insert(orm.HistoryEntry),
        [{"node_pk": pk, "revision": public.revision, "at": now, "model": model, "change": change}],
    )
    announce(
        session,
        data.id,
        revision=public.revision,
        created_at=public.created_at,
        model=model,
        created=stored is None,
    )
    return public


def checked(
    session: Session,
    stored: Stored | None,
    old: dict[str, Any] | None,
    data: NodeCreate,
    *,
    actor: Principal,
) -> NodeCreate:
    """``data`` with its device-type version pinned, once every rule of a write holds.

    In order: where the actor may place it, the node's own rules (with its
    device type's limit), uniqueness across the server, what its edges and
    connections lead to, and the variables other nodes feed.
    """
    check_placement(session, actor, old, data)
    data, nv_limit = pin_device_type(session, kept_version(old, data))
    rules.check_node(data, nv_limit=nv_limit)
    check_unique(session, data, own_pk=stored.pk if stored else None, actor=actor)
    check_references(session, data, actor=actor, old=old)
    if stored is not None:
        check_incoming(session, data, actor)
    return data


def kept_version(old: dict[str, Any] | None, data: NodeCreate) -> NodeCreate:
    """``data``, keeping the stored device-type version when it names the same type and
    no version."""
    if (
        old is None
        or data.device_type != old["device_type"]
        or data.device_type_version is not None
    ):
        return data
    return data.model_copy(update={"device_type_version": old["device_type_version"]})


def _public(
    stored: Stored | None, data: NodeCreate, now: datetime, *, keep_server_fields: bool
) -> NodePublic:
    """The node as it will read: ``data`` with its revision and times."""
    if stored is None:
        revision = data.revision if keep_server_fields and data.revision else 1
        created = data.created_at if keep_server_fields and data.created_at else now
        updated = data.updated_at if keep_server_fields and data.updated_at else now
    else:
        revision, created, updated = stored.revision + 1, stored.created_at, now
    return NodePublic.model_validate(
        {
            **data.model_dump(exclude=set(SERVER_FIELDS)),
            "revision": revision,
            "created_at": created,
            "updated_at": updated,
        }
    )


def _write_row(
    session: Session,
    stored: Stored | None,
    old: dict[str, Any] | None,
    data: NodeCreate,
    public: NodePublic,
    document: bytes,
    lom_offset: int,
) -> tuple[int, set[str], dict[str, Any]]:
    """Insert or update the node's row and its version (``node_versions``, the revision
    checked against the stored one); its pk, the models whose child rows changed, and the
    change as a merge patch."""
    columns = {**rows.node_columns(data), "document": document, "lom_offset": lom_offset}
    version = {
        "revision": public.revision,
        "rendered_revision": public.revision,
        "updated_at": public.updated_at,
    }
    if stored is None:
        pk = session.execute(
            insert(orm.Node).returning(orm.Node.pk),
            [{**columns, "created_at": public.created_at}],
        ).scalar_one()
        session.execute(insert(orm.NodeVersion), [{"node_pk": pk, **version}])
        return pk, set(rows.CHILD_MODELS), editable(orjson.loads(document))
    done = session.execute(
        update(orm.NodeVersion)
        .where(orm.NodeVersion.node_pk == stored.pk, orm.NodeVersion.revision == stored.revision)
        .values(**version)
        .execution_options(synchronize_session=False)
    )
    if done.rowcount != 1:  # type: ignore[attr-defined]
        raise PreconditionFailed(f"node {data.id!r} changed while this request ran")
    session.execute(
        update(orm.Node)
        .where(orm.Node.pk == stored.pk)
        .values(**columns)
        .execution_options(synchronize_session=False)
    )
    changed, change = changes(stored, document, old)
    return stored.pk, changed, change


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


def label_of(change: dict[str, Any]) -> str:
    """The history label of a change: the one model it touches, or ``node``."""
    lom = change.get("lom")
    top = set(change) - {"lom"}
    if not top and isinstance(lom, dict) and len(lom) == 1:
        return str(next(iter(lom)))
    return "node"
