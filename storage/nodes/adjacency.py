"""The adjacency's revision: one counter in the database, so every server process agrees.

Every transaction that changes a node's adjacency (or adds or removes a
node) moves the counter and records which nodes it changed; an import
records the whole graph.  Moving the counter takes its row's lock until the
transaction ends, so revisions commit in their own order on PostgreSQL
too: a reader that has seen revision ``n`` has seen everything before it.
A process holding the graph in memory asks for the changes since the
revision it holds, and patches or reloads.
"""

from __future__ import annotations

from collections.abc import Iterable

from sqlalchemy import insert, select, update
from sqlalchemy.orm import Session

from storage import orm
from storage.types import utcnow

WHOLE_GRAPH = None
"""A change to everything (an import): reload rather than patch."""


def bump(session: Session, node_ids: Iterable[str] | None) -> int:
    """Move the counter for a change to ``node_ids`` (None: the whole graph); the new revision."""
    revision = session.execute(
        update(orm.AdjacencyRevision)
        .where(orm.AdjacencyRevision.id == 1)
        .values(revision=orm.AdjacencyRevision.revision + 1)
        .returning(orm.AdjacencyRevision.revision)
    ).scalar_one_or_none()
    if revision is None:  # the migration's row is gone (a wiped database): count afresh
        revision = 1
        session.execute(insert(orm.AdjacencyRevision), [{"id": 1, "revision": revision}])
    ids: list[str | None] = [None] if node_ids is None else [*sorted(set(node_ids))]
    session.execute(
        insert(orm.AdjacencyChange),
        [{"revision": revision, "node_id": node_id, "at": utcnow()} for node_id in ids],
    )
    return int(revision)


def revision(session: Session) -> int:
    found = session.scalar(
        select(orm.AdjacencyRevision.revision).where(orm.AdjacencyRevision.id == 1)
    )
    return int(found or 0)


def changes_since(session: Session, known: int) -> tuple[int, set[str] | None]:
    """The revision now, and the nodes changed after ``known`` (None: reload everything)."""
    now = revision(session)
    if now == known:
        return now, set()
    if now < known:  # the counter was reset (a wiped database): nothing held is current
        return now, WHOLE_GRAPH
    changed: set[str] = set()
    for (node_id,) in session.execute(
        select(orm.AdjacencyChange.node_id).where(
            orm.AdjacencyChange.revision > known, orm.AdjacencyChange.revision <= now
        )
    ):
        if node_id is None:
            return now, WHOLE_GRAPH
        changed.add(node_id)
    return now, changed
