"""What callers do to nodes: create, replace, patch (a node or one model), delete."""

from __future__ import annotations

from typing import Any

from sqlalchemy import (
    delete,
    select,
)
from sqlalchemy.orm import Session

from lom import merge_patch
from lom.access import Principal
from lom.errors import (
    Duplicate,
    Forbidden,
    InUse,
    Invalid,
)
from lom.lom import MODEL_PATHS, MODEL_TYPES
from lom.node import (
    SERVER_FIELDS,
    NodeCreate,
    NodePublic,
)
from lom.types import Model
from storage import events, orm
from storage.nodes import adjacency, rows
from storage.nodes.checks import check_placement, reachable, reached
from storage.nodes.reads import referring_nodes
from storage.nodes.stored import check_precondition, editable, etag, lock, lock_for_write
from storage.nodes.write import instantiate, save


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


def _detach(session: Session, other_id: str, gone: str, actor: Principal) -> None:
    stored = lock(session, other_id)
    content = editable(stored.doc())
    lom = content["lom"]
    lom["adjacency"]["edges"] = [e for e in lom["adjacency"]["edges"] if e["to"] != gone]
    for block in rows.blocks_of(lom["control"]):
        for nv in block["network_variables"]:
            nv["connections"] = [c for c in nv["connections"] if c["node"] != gone]
    save(session, stored, NodeCreate.model_validate(content), actor=actor)
