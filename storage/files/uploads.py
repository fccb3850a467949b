"""tus 1.0.0 uploads into a node's files: creation, resumable appends, checksums, expiry.

An upload is a row and its received chunks; nothing reaches the node's
directory until the last byte has arrived (and, for a mesh, it loaded), when
it is published atomically like any file.  The row then stays, without its
chunks, until it expires: a client whose answer to the last PATCH was lost
asks HEAD and learns that the offset is the length, as tus expects.  Rows
long expired are purged when a new upload is created.

An upload is its creator's alone: :func:`get`, which every later request
goes through, answers anyone else exactly as it answers for an id that does
not exist.  The id is 128 random bits.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import secrets
from dataclasses import dataclass
from datetime import datetime, timedelta

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from lom import files as lom_files
from lom.access import Principal
from lom.errors import (
    BadRequest,
    ChecksumMismatch,
    Conflict,
    Gone,
    Invalid,
    NotFound,
    ReadOnly,
    TooLarge,
)
from lom.files import Inspector
from storage import files, nodes, orm, quotas
from storage.files.blobs import BlobStore
from storage.files.transfers import require_opener

CHECKSUMS = {"sha1": hashlib.sha1, "sha256": hashlib.sha256}
MeshCheck = Inspector


@dataclass(frozen=True, slots=True)
class Appended:
    offset: int
    done: bool
    refused: Invalid | None = None
    """Set when the finished upload failed its check; it has been discarded."""


def parse_metadata(header: str) -> dict[str, str]:
    """``Upload-Metadata``: comma-separated ``key base64value`` pairs."""
    out: dict[str, str] = {}
    for pair in filter(None, (p.strip() for p in header.split(","))):
        key, _, value = pair.partition(" ")
        try:
            out[key] = base64.b64decode(value.strip(), validate=True).decode() if value else ""
        except (binascii.Error, UnicodeDecodeError) as exc:
            raise Invalid(
                f"Upload-Metadata {key!r} is not base64 text",
                loc=("Upload-Metadata", key),
                part="header",
            ) from exc
    return out


PURGE_AFTER = timedelta(days=1)
"""How long an expired upload still answers 410 before it is forgotten (then 404)."""
ID_BYTES = 16
"""An upload id's random bytes (128 bits, 32 hex digits)."""


def no_upload(uid: str) -> NotFound:
    """What an upload that does not exist answers, and one the caller did not create."""
    return NotFound(f"no upload {uid!r}", loc=("upload",))


def create(
    session: Session,
    blobs: BlobStore,
    node_id: str,
    *,
    length: int,
    metadata_header: str,
    now: datetime,
    max_bytes: int,
    expires_s: int,
    check: MeshCheck,
    caller: Principal,
    quota: int | None = None,
) -> tuple[orm.Upload, Appended | None]:
    """A new upload of ``caller``'s; one of no bytes is finished at once (see the Appended)."""
    if length > max_bytes:
        raise TooLarge(
            f"files are at most {max_bytes} bytes", loc=("Upload-Length",), part="header"
        )
    metadata = parse_metadata(metadata_header)
    name = metadata.get("filename")
    if not name:
        raise Invalid(
            "Upload-Metadata needs a filename", loc=("Upload-Metadata", "filename"), part="header"
        )
    try:
        lom_files.check_name(name)
    except Invalid as exc:
        raise Invalid(exc.message, loc=("Upload-Metadata", "filename"), part="header") from exc
    node_pk = nodes.pk_of(session, node_id)
    if "index" in metadata:
        text = metadata["index"]
        if not (text.isascii() and text.isdigit() and len(text) <= 10):  # not "²", " 5", "1_0"
            raise Invalid(
                "index is a whole number", loc=("Upload-Metadata", "index"), part="header"
            )
        index = int(text)
        if index in files.GENERATED:
            raise ReadOnly(
                f"file {index} is generated", loc=("Upload-Metadata", "index"), part="header"
            )
        if not lom_files.FIRST_FREE <= index <= lom_files.MAX_INDEX:
            raise Invalid(
                f"file indexes run to {lom_files.MAX_INDEX}",
                loc=("Upload-Metadata", "index"),
                part="header",
            )
    else:
        index = files.next_free_index(session, node_id)
    quotas.check_node_bytes(session, node_pk, index, length, quota)  # again when it is done
    media = metadata.get("filetype") or lom_files.MEDIA_TYPES.get(
        lom_files.extension(name), "application/octet-stream"
    )
    row = orm.Upload(
        id=secrets.token_hex(ID_BYTES),
        node_pk=node_pk,
        file_index=index,
        name=name,
        media_type=media[:100],
        metadata_header=metadata_header[:2000],
        length=length,
        offset=0,
        chunks=0,
        created_at=now,
        expires_at=now + timedelta(seconds=expires_s),
        completed_at=None,
        token_id=caller.key,
    )
    session.execute(delete(orm.Upload).where(orm.Upload.expires_at < now - PURGE_AFTER))
    session.add(row)
    session.flush()
    if length == 0:
        return row, _finish(session, blobs, node_id, row, now, check, quota)
    return row, None


def get(
    session: Session,
    node_id: str,
    uid: str,
    now: datetime,
    *,
    caller: Principal,
    lock: bool = False,
) -> orm.Upload:
    """The upload ``caller`` created as ``uid``; anyone else's is as missing as no upload."""
    node_pk = nodes.pk_of(session, node_id)
    query = select(orm.Upload).where(orm.Upload.id == uid, orm.Upload.node_pk == node_pk)
    row = session.scalars(query.with_for_update() if lock else query).one_or_none()
    if row is None:
        raise no_upload(uid)
    # before its expiry: a 410 would tell a stranger that it exists
    require_opener(caller, row.token_id, no_upload(uid))
    if now > row.expires_at:
        raise Gone(f"upload {uid} expired at {row.expires_at.isoformat()}", loc=("upload",))
    return row


def append(
    session: Session,
    blobs: BlobStore,
    node_id: str,
    uid: str,
    *,
    offset: int,
    data: bytes,
    checksum: str | None,
    now: datetime,
    check: MeshCheck,
    caller: Principal,
    quota: int | None = None,
) -> Appended:
    row = get(session, node_id, uid, now, caller=caller, lock=True)
    if offset != row.offset:
        raise Conflict(
            f"Upload-Offset is {row.offset}, not {offset}",
            loc=("Upload-Offset",),
            part="header",
            extra={"upload_offset": row.offset},
        )
    if row.offset + len(data) > row.length:
        raise TooLarge(f"the upload is {row.length} bytes long", loc=("body",))
    if checksum is not None:
        _verify(checksum, data)
    if row.completed_at is not None:
        return Appended(row.offset, done=True)  # a repeated empty PATCH at the end
    session.add(orm.UploadChunk(upload_id=row.id, seq=row.chunks, data=data))
    row.chunks += 1
    row.offset += len(data)
    if row.offset < row.length:
        session.flush()
        return Appended(row.offset, done=False)
    return _finish(session, blobs, node_id, row, now, check, quota)


def _finish(
    session: Session,
    blobs: BlobStore,
    node_id: str,
    row: orm.Upload,
    now: datetime,
    check: MeshCheck,
    quota: int | None,
) -> Appended:
    """Publish the complete upload (a mesh must load first), or discard it."""
    session.flush()
    content = b"".join(
        session.scalars(
            select(orm.UploadChunk.data)
            .where(orm.UploadChunk.upload_id == row.id)
            .order_by(orm.UploadChunk.seq)
        )
    )
    try:
        facts = check(content, row.name, row.media_type)
    except Invalid as exc:
        _discard(session, row.id)
        return Appended(row.offset, done=True, refused=exc)
    files.put(
        session,
        blobs,
        node_id,
        row.file_index,
        name=row.name,
        media_type=row.media_type,
        data=content,
        mesh=facts,
        quota=quota,
    )
    session.execute(delete(orm.UploadChunk).where(orm.UploadChunk.upload_id == row.id))
    row.completed_at = now
    return Appended(row.offset, done=True)


def terminate(
    session: Session, node_id: str, uid: str, now: datetime, *, caller: Principal
) -> None:
    """Abandon the upload; a finished one is only forgotten (its file stays)."""
    row = get(session, node_id, uid, now, caller=caller, lock=True)
    _discard(session, row.id)


def _verify(header: str, data: bytes) -> None:
    algorithm, _, encoded = header.strip().partition(" ")
    digest = CHECKSUMS.get(algorithm.lower())
    if digest is None:
        raise BadRequest(
            f"unsupported checksum algorithm {algorithm!r}; use sha1 or sha256",
            loc=("Upload-Checksum",),
            part="header",
        )
    try:
        expected = base64.b64decode(encoded.strip(), validate=True)
    except binascii.Error as exc:
        raise BadRequest(
            "Upload-Checksum is not base64", loc=("Upload-Checksum",), part="header"
        ) from exc
    if digest(data).digest() != expected:
        raise ChecksumMismatch(
            "the chunk does not match its Upload-Checksum; it was discarded",
            loc=("Upload-Checksum",),
            part="header",
        )


def _discard(session: Session, uid: str) -> None:
    session.execute(delete(orm.Upload).where(orm.Upload.id == uid))
