"""File writes are node writes: the revision moves, the document's ETag with it, a ``lom``
event says so, and a refused write leaves the node as it was."""

from __future__ import annotations

import pytest

from lom.access import SYSTEM
from lom.errors import NotFound, TooLarge
from lom.node import NodeCreate
from storage import events, files, nodes
from storage.files.blobs import DatabaseBlobs
from tests.factories import create, unique

pytestmark = pytest.mark.anyio
BLOBS = DatabaseBlobs(64)


def lom_events(session, node_id: str, after: int) -> list[events.Entry]:
    topic = frozenset({events.node_topic(node_id)})
    return [e for e in events.after(session, after, topics=topic) if e.kind == "lom"]


def test_writing_and_deleting_a_file_moves_the_revision_and_emits(database):
    node_id = unique()
    with database.write() as s:
        nodes.create_node(s, NodeCreate(id=node_id, name="A"), actor=SYSTEM)
        etag0 = nodes.document(s, node_id).etag
    with database.write() as s:
        seq = events.last_seq(s)  # events are appended at commit
        files.put(s, BLOBS, node_id, 2, name="a.bin", media_type="application/x-a", data=b"a")
    with database.write() as s:
        etag1 = nodes.document(s, node_id).etag
        files.remove(s, node_id, 2)
    with database.read() as s:
        stored = nodes.document(s, node_id)
        after, etag2 = stored.body, stored.etag
        found = lom_events(s, node_id, seq)
        history = nodes.history(s, node_id, cursor=None, limit=10).items

    assert len({etag0, etag1, etag2}) == 3
    assert [e.data["revision"] for e in found] == [2, 3]
    assert [e.data["model"] for e in found] == ["files", "files"]
    assert found[-1].data["etag"] == etag2
    assert b'"revision":3' in after.replace(b" ", b"")
    assert [h.revision for h in history] == [1, 2, 3]


def test_a_refused_file_write_moves_nothing(database):
    node_id = unique()
    with database.write() as s:
        nodes.create_node(s, NodeCreate(id=node_id, name="A"), actor=SYSTEM)
        etag0 = nodes.document(s, node_id).etag
    with database.read() as s:
        seq = events.last_seq(s)
    with pytest.raises(TooLarge), database.write() as s:
        files.put(s, BLOBS, node_id, 2, name="a.bin", media_type="x/y", data=b"ab", quota=1)
    with pytest.raises(NotFound), database.write() as s:
        files.remove(s, node_id, 5)
    with database.read() as s:
        etag1 = nodes.document(s, node_id).etag
        assert lom_events(s, node_id, seq) == []
    assert etag1 == etag0


async def test_the_documents_etag_over_http_changes_with_a_file(client):
    """Through the fast path's document read: the cached document is the new one."""
    node = await create(client)
    first = await client.get(f"/nodes/{node['id']}")
    put = await client.put(
        f"/nodes/{node['id']}/files/3",
        params={"name": "x.bin"},
        content=b"xyz",
        headers={"content-type": "application/octet-stream"},
    )
    assert put.status_code == 200, put.text
    second = await client.get(f"/nodes/{node['id']}")
    stale = await client.get(
        f"/nodes/{node['id']}", headers={"if-none-match": first.headers["etag"]}
    )

    assert second.headers["etag"] != first.headers["etag"]
    assert second.json()["revision"] == first.json()["revision"] + 1
    assert stale.status_code == 200
