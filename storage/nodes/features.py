"""Lookups across nodes: a static feature by guid or kind, a tag and where it has been."""

from __future__ import annotations

from typing import Any, TypeVar

from sqlalchemy import Select, and_, or_, select
from sqlalchemy.orm import Session

from lom.access import Reach
from lom.errors import NotFound
from lom.features import FeaturePage, LocatedFeature, LocatedTag, Sighting, SightingPage, TagPage
from lom.pages import decode_cursor, decode_int_cursor, encode_cursor, not_a_cursor
from storage import orm
from storage.nodes import reaches

Q = TypeVar("Q", bound=Select[*tuple[Any, ...]])


def _within(query: Q, reach: Reach | None) -> Q:
    """Only what the nodes a limited caller reaches hold (the query joins ``orm.Node``)."""
    return query if reach is None else query.where(reaches(reach))


def static_feature(session: Session, guid: str, *, reach: Reach | None = None) -> LocatedFeature:
    row = session.execute(
        _within(
            select(orm.StaticFeature, orm.Node.id)
            .join(orm.Node, orm.Node.pk == orm.StaticFeature.node_pk)
            .where(orm.StaticFeature.guid == guid),
            reach,
        )
    ).one_or_none()
    if row is None:
        raise NotFound(f"no static feature {guid!r}", loc=("guid",))
    return _feature(row[0], row[1])


def static_features(
    session: Session,
    *,
    kind: str | None,
    cursor: str | None,
    limit: int,
    reach: Reach | None = None,
) -> FeaturePage:
    """Static features in guid order, a page at a time."""
    query = _within(
        select(orm.StaticFeature, orm.Node.id).join(
            orm.Node, orm.Node.pk == orm.StaticFeature.node_pk
        ),
        reach,
    )
    if kind is not None:
        query = query.where(orm.StaticFeature.kind == kind)
    if cursor is not None:
        query = query.where(orm.StaticFeature.guid > decode_cursor(cursor))
    found = session.execute(query.order_by(orm.StaticFeature.guid).limit(limit + 1)).all()
    items = [_feature(f, node) for f, node in found[:limit]]
    more = len(found) > limit
    return FeaturePage(items=items, next_cursor=encode_cursor(items[-1].guid) if more else None)


def _feature(f: orm.StaticFeature, node_id: str) -> LocatedFeature:
    position = None if f.x is None or f.y is None or f.z is None else (f.x, f.y, f.z)
    return LocatedFeature(guid=f.guid, kind=f.kind, label=f.label, position=position, node=node_id)


def tag_location(
    session: Session, tag: str, *, sightings: int, reach: Reach | None = None
) -> LocatedTag:
    """Which node's domain holds ``tag`` now, and its latest sightings."""
    row = session.execute(
        _within(
            select(orm.Tag, orm.Node.id)
            .join(orm.Node, orm.Node.pk == orm.Tag.node_pk)
            .where(orm.Tag.tag == tag),
            reach,
        )
    ).one_or_none()
    if row is None:
        raise NotFound(f"tag {tag!r} is in no node's domain", loc=("tag",))
    located = _tag(row[0], row[1])
    located.sightings = tag_sightings(session, tag, limit=sightings, reach=reach).items
    return located


def tags(
    session: Session,
    *,
    kind: str | None,
    cursor: str | None,
    limit: int,
    reach: Reach | None = None,
) -> TagPage:
    """Tags in id order, a page at a time, with the node holding each."""
    query = _within(
        select(orm.Tag, orm.Node.id).join(orm.Node, orm.Node.pk == orm.Tag.node_pk), reach
    )
    if kind is not None:
        query = query.where(orm.Tag.kind == kind)
    if cursor is not None:
        query = query.where(orm.Tag.tag > decode_cursor(cursor))
    found = session.execute(query.order_by(orm.Tag.tag).limit(limit + 1)).all()
    items = [_tag(t, n) for t, n in found[:limit]]
    more = len(found) > limit
    return TagPage(items=items, next_cursor=encode_cursor(items[-1].tag) if more else None)


def tag_sightings(
    session: Session,
    tag: str,
    *,
    limit: int,
    cursor: str | None = None,
    reach: Reach | None = None,
) -> SightingPage:
    """The tag's sightings, newest first, a page at a time."""
    query = select(orm.Sighting).where(orm.Sighting.tag == tag)
    if reach is not None:  # only sightings in nodes the caller reaches
        query = query.join(orm.Node, orm.Node.id == orm.Sighting.node_id).where(reaches(reach))
    if cursor is not None:  # older than the last one given: (seen_at, pk) before it
        last = session.get(orm.Sighting, decode_int_cursor(cursor))
        if last is None or last.tag != tag:
            raise not_a_cursor()
        query = query.where(
            or_(
                orm.Sighting.seen_at < last.seen_at,
                and_(orm.Sighting.seen_at == last.seen_at, orm.Sighting.pk < last.pk),
            )
        )
    found = session.scalars(
        query.order_by(orm.Sighting.seen_at.desc(), orm.Sighting.pk.desc()).limit(limit + 1)
    ).all()
    items = [Sighting(node=s.node_id, reader=s.reader, seen_at=s.seen_at) for s in found[:limit]]
    more = len(found) > limit
    return SightingPage(
        items=items, next_cursor=encode_cursor(str(found[limit - 1].pk)) if more else None
    )


def _tag(t: orm.Tag, node_id: str) -> LocatedTag:
    return LocatedTag.model_validate(
        {
            "tag": t.tag,
            "kind": t.kind,
            "label": t.label,
            "reader": t.reader,
            "last_seen": t.last_seen,
            "node": node_id,
        }
    )
