"""Content-addressed blob store: identical bytes are stored once, under their sha256.

Two backends share one interface.  The database backend (the default) keeps
the bytes in fixed-size rows of ``blob_chunks``, so every server process
sees the same files and a range reads only the rows it covers; the
filesystem backend keeps one file per blob under a directory and seeks.
Either way the ``blobs`` row is written in the caller's transaction, so a
file is published with the directory entry that points at it.  Blobs no file
points at any more are collected by storage.runtime.housekeeping after a grace
period, under the same per-content lock a writer takes.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from storage import orm
from storage.config import Settings
from storage.types import utcnow

LOCK_CLASS = 0x4C4F4D42
"""The advisory locks of blob contents ("LOMB"), with a hash of the sha256 as the second key."""


def lock(session: Session, digest: str) -> None:
    """Hold ``digest``'s lock until the transaction ends (PostgreSQL; SQLite's writers take
    turns already)."""
    if session.get_bind().dialect.name == "postgresql":
        session.execute(select(func.pg_advisory_xact_lock(LOCK_CLASS, func.hashtext(digest))))


class BlobStore:
    """Puts and reads blobs; subclasses decide where the bytes live."""

    def __init__(self, chunk_bytes: int) -> None:
        self.chunk_bytes = chunk_bytes

    def put(self, session: Session, data: bytes) -> str:
        """Store ``data`` (once per content) and return its sha256.

        The content's lock (:func:`lock`) is held until the caller's transaction ends, so
        the collector cannot take a blob between this finding it and a file pointing at it.
        """
        digest = hashlib.sha256(data).hexdigest()
        lock(session, digest)
        if session.scalar(select(orm.Blob.sha256).where(orm.Blob.sha256 == digest)) is None:
            session.add(orm.Blob(sha256=digest, size=len(data), created_at=utcnow()))
            session.flush()
            self._write(session, digest, data)
        return digest

    def remove(self, session: Session, digest: str) -> None:
        """Forget a blob nothing points at (the caller holds its lock and has checked)."""
        session.execute(delete(orm.BlobChunk).where(orm.BlobChunk.sha256 == digest))
        session.execute(delete(orm.Blob).where(orm.Blob.sha256 == digest))

    def read(self, session: Session, digest: str, start: int, stop: int) -> Iterator[bytes]:
        """Bytes ``start`` to ``stop`` (exclusive), a chunk at a time."""
        raise NotImplementedError

    def _write(self, session: Session, digest: str, data: bytes) -> None:
        raise NotImplementedError

    @staticmethod
    def from_settings(settings: Settings) -> BlobStore:
        if settings.blob_backend == "filesystem":
            return FilesystemBlobs(settings.blob_dir, settings.blob_chunk_bytes)
        return DatabaseBlobs(settings.blob_chunk_bytes)


class DatabaseBlobs(BlobStore):
    def _write(self, session: Session, digest: str, data: bytes) -> None:
        size = self.chunk_bytes
        session.add_all(
            orm.BlobChunk(sha256=digest, seq=seq, data=data[offset : offset + size])
            for seq, offset in enumerate(range(0, len(data), size))
        )
        session.flush()

    READ_AHEAD = 16
    """Chunk rows fetched per query: few round trips, bounded memory."""

    def read(self, session: Session, digest: str, start: int, stop: int) -> Iterator[bytes]:
        if stop <= start:
            return
        size = self.chunk_bytes
        first, last = start // size, (stop - 1) // size
        for low in range(first, last + 1, self.READ_AHEAD):
            high = min(low + self.READ_AHEAD - 1, last)
            found = session.execute(
                select(orm.BlobChunk.seq, orm.BlobChunk.data)
                .where(orm.BlobChunk.sha256 == digest, orm.BlobChunk.seq.between(low, high))
                .order_by(orm.BlobChunk.seq)
            ).all()
            if [seq for seq, _ in found] != list(range(low, high + 1)):
                raise LookupError(f"blob {digest} lacks chunks in {low}..{high}")
            for seq, data in found:
                base = seq * size
                yield bytes(data[max(start - base, 0) : min(stop - base, len(data))])


class FilesystemBlobs(BlobStore):
    def __init__(self, root: Path, chunk_bytes: int) -> None:
        super().__init__(chunk_bytes)
        self.root = root

    def path(self, digest: str) -> Path:
        return self.root / digest[:2] / digest[2:4] / digest

    def _write(self, session: Session, digest: str, data: bytes) -> None:
        target = self.path(digest)
        if target.exists():
            return
        target.parent.mkdir(parents=True, exist_ok=True)
        # write aside and rename: a reader never sees half a blob
        with tempfile.NamedTemporaryFile(dir=target.parent, delete=False) as handle:
            handle.write(data)
        os.replace(handle.name, target)

    def remove(self, session: Session, digest: str) -> None:
        """The row, then the file, before the commit: a writer of the same content waits on
        the lock and writes it afresh."""
        super().remove(session, digest)
        self.path(digest).unlink(missing_ok=True)

    def strays(self, older_than: float) -> Iterator[Path]:
        """Files under the root last written before ``older_than`` (epoch seconds): blobs,
        and what a writer that died left aside; the caller keeps those with a row."""
        if not self.root.is_dir():
            return
        for path in self.root.glob("??/??/*"):
            try:
                if path.is_file() and path.stat().st_mtime < older_than:
                    yield path
            except FileNotFoundError:  # taken meanwhile
                continue

    def read(self, session: Session, digest: str, start: int, stop: int) -> Iterator[bytes]:
        with self.path(digest).open("rb") as handle:
            handle.seek(start)
            left = stop - start
            while left > 0:
                data = handle.read(min(self.chunk_bytes, left))
                if not data:
                    raise LookupError(f"blob {digest} is shorter than its record")
                left -= len(data)
                yield data
