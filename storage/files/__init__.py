"""Node files: the directory of each node, the bytes behind it, and the ways to move them.

:mod:`.entries` is the directory (list, read, put, delete; the generated
configuration-property files), re-exported here as the files service.
:mod:`.blobs` keeps the bytes, once each, under their sha256;
:mod:`.transfers` are the LonMark-style transfer sessions and
:mod:`.uploads` the tus uploads, both writing through :mod:`.entries`.
Functions take the caller's session and never commit.
"""

from storage.files.entries import (
    GENERATED,
    Stored,
    directory,
    etag,
    get,
    info,
    next_free_index,
    put,
    read,
    remove,
)

__all__ = [
    "GENERATED",
    "Stored",
    "directory",
    "etag",
    "get",
    "info",
    "next_free_index",
    "put",
    "read",
    "remove",
]
