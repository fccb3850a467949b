"""Node files service: the directory, reading a file's bytes, writing and deleting files.

Functions take the caller's session and never commit.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from lom import files
from lom.access import SYSTEM
from lom.errors import Invalid, NotFound, ReadOnly
from lom.files import Directory, FileInfo, MeshFacts
from lom.node import NodeCreate
from storage import nodes, orm, quotas
from storage.files.blobs import BlobStore
from storage.nodes import rows
from storage.types import utcnow

GENERATED = {files.CP_TEMPLATE: "cp-template", files.CP_VALUES: "cp-values"}


@dataclass(frozen=True, slots=True)
class Stored:
    """What a download needs: the entry, and its bytes when they are generated."""

    info: FileInfo
    content: bytes | None = None

    @property
    def size(self) -> int:
        return self.info.size


def etag(digest: str) -> str:
    return f"sha256:{digest}"


def directory(session: Session, node_id: str) -> Directory:
    """The node's files by index, the two generated ones first."""
    pk, document = _node(session, node_id)
    entries = [_generated(node_id, index, document).info for index in GENERATED]
    found = session.scalars(
        select(orm.NodeFile).where(orm.NodeFile.node_pk == pk).order_by(orm.NodeFile.idx)
    )
    entries += [_info(node_id, f) for f in found]
    return Directory(node=node_id, files=entries)


def get(session: Session, node_id: str, index: int) -> Stored:
    if index in GENERATED:
        _, document = _node(session, node_id)
        return _generated(node_id, index, document)
    # one probe for node and entry: a download should not load the node's document
    found = session.execute(
        select(orm.Node.pk, orm.NodeFile)
        .outerjoin(
            orm.NodeFile, (orm.NodeFile.node_pk == orm.Node.pk) & (orm.NodeFile.idx == index)
        )
        .where(orm.Node.id == node_id)
    ).one_or_none()
    if found is None:
        raise NotFound(f"no node {node_id!r}", loc=("id",))
    if found[1] is None:
        raise NotFound(f"node {node_id!r} has no file {index}", loc=("index",))
    return Stored(_info(node_id, found[1]))


def read(
    session: Session, blobs: BlobStore, stored: Stored, start: int, stop: int
) -> Iterator[bytes]:
    """The file's bytes from ``start`` to ``stop`` (exclusive)."""
    if stored.content is not None:
        yield stored.content[start:stop]
        return
    yield from blobs.read(session, stored.info.sha256, start, stop)


def put(
    session: Session,
    blobs: BlobStore,
    node_id: str,
    index: int,
    *,
    name: str,
    media_type: str,
    data: bytes,
    mesh: MeshFacts | None = None,
    quota: int | None = None,
) -> FileInfo:
    """Store ``data`` as file ``index`` of the node, replacing what was there.

    ``mesh`` is what an inspection found the bytes to be (the caller checks a
    mesh before it is stored: storage does not read meshes); ``quota`` is the
    most bytes the node's files may take with this one.
    """
    if index in GENERATED:
        raise ReadOnly(f"file {index} is generated from the control model", loc=("index",))
    if not files.FIRST_FREE <= index <= files.MAX_INDEX:
        raise Invalid(f"file indexes run from 0 to {files.MAX_INDEX}", loc=("index",))
    files.check_name(name)
    stored = nodes.lock(session, node_id)
    pk = stored.pk
    quotas.check_node_bytes(session, pk, index, len(data), quota)
    digest = blobs.put(session, data)
    session.execute(
        delete(orm.NodeFile).where(orm.NodeFile.node_pk == pk, orm.NodeFile.idx == index)
    )
    entry = orm.NodeFile(
        node_pk=pk,
        idx=index,
        name=name,
        media_type=media_type,
        sha256=digest,
        size=len(data),
        created_at=utcnow(),
        mesh=mesh.model_dump(mode="json") if mesh is not None else None,
    )
    session.add(entry)
    session.flush()
    _moved(session, stored)
    return _info(node_id, entry)


def next_free_index(session: Session, node_id: str) -> int:
    pk = nodes.pk_of(session, node_id)
    used = set(session.scalars(select(orm.NodeFile.idx).where(orm.NodeFile.node_pk == pk)))
    index = files.FIRST_FREE
    while index in used:
        index += 1
    if index > files.MAX_INDEX:
        raise Invalid(f"node {node_id!r} has no free file index", loc=("index",))
    return index


def remove(session: Session, node_id: str, index: int) -> None:
    if index in GENERATED:
        raise ReadOnly(f"file {index} is generated from the control model", loc=("index",))
    stored = nodes.lock(session, node_id)
    done = session.execute(
        delete(orm.NodeFile).where(orm.NodeFile.node_pk == stored.pk, orm.NodeFile.idx == index)
    )
    if done.rowcount == 0:  # type: ignore[attr-defined]
        raise NotFound(f"node {node_id!r} has no file {index}", loc=("index",))
    _moved(session, stored)


def _moved(session: Session, stored: nodes.Stored) -> None:
    """A file written or deleted is a change of the node: its revision moves, so its
    document's ETag does, and a ``lom`` event says so, through the one write path
    (:func:`storage.nodes.save`) with the content as it was.  The caller was allowed the
    file write; the save only restamps the node, so it runs as the system."""
    content = nodes.editable(stored.doc())
    nodes.save(session, stored, NodeCreate.model_validate(content), actor=SYSTEM, label="files")


def _node(session: Session, node_id: str) -> tuple[int, dict[str, object]]:
    stored = nodes.find(session, node_id)
    return stored.pk, stored.doc()


def _info(node_id: str, entry: orm.NodeFile) -> FileInfo:
    return info(
        node_id,
        entry.idx,
        entry.name,
        entry.media_type,
        entry.sha256,
        entry.size,
        entry.created_at,
        entry.mesh,
    )


def info(
    node_id: str,
    index: int,
    name: str,
    media_type: str,
    digest: str,
    size: int,
    created_at: datetime,
    mesh: dict[str, Any] | None = None,
) -> FileInfo:
    """A directory entry from its stored columns."""
    return FileInfo(
        index=index,
        name=name,
        media_type=media_type,
        size=size,
        sha256=digest,
        etag=etag(digest),
        created_at=created_at,
        href=files.node_file_uri(node_id, index),
        mesh=MeshFacts.model_validate(mesh) if mesh is not None else None,
    )


def _generated(node_id: str, index: int, document: dict[str, object]) -> Stored:
    """Index 0 lists the configuration properties, index 1 their values (JSON)."""
    lom = document["lom"]
    assert isinstance(lom, dict)
    properties = [
        (block["name"], cp)
        for block in rows.blocks_of(lom["control"])
        for cp in block["configuration_properties"]
    ]
    body: dict[str, Any]
    if index == files.CP_TEMPLATE:
        body = {
            "node": node_id,
            "format": "lom-cp-template/1",
            "properties": [
                {
                    "block": b,
                    "name": cp["name"],
                    "type": cp["type"],
                    "description": cp["description"],
                }
                for b, cp in properties
            ],
        }
    else:
        body = {
            "node": node_id,
            "format": "lom-cp-values/1",
            "values": {f"{b}.{cp['name']}": cp["value"] for b, cp in properties},
        }
    content = json.dumps(body, indent=1).encode()
    digest = hashlib.sha256(content).hexdigest()
    updated = document["updated_at"]
    assert isinstance(updated, str)
    info = FileInfo(
        index=index,
        name=GENERATED[index],
        media_type="application/json",
        size=len(content),
        sha256=digest,
        etag=etag(digest),
        created_at=datetime.fromisoformat(updated),
        generated=True,
        href=files.node_file_uri(node_id, index),
    )
    return Stored(info, content)
