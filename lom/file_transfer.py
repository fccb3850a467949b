"""LonMark file transfer, as HTTP resources: requests, statuses and the session body.

The names follow SNVT_file_req (request), SNVT_file_status (status) and
SNVT_file_pos (random-access pointer and length).  A file moves in slices
(32 bytes by default, at most 228 as LonTalk allows) grouped into windows
(6 slices); the receiver acknowledges each window, and a slice shorter than
the slice size, empty when the length is an exact multiple, ends the file.
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Annotated, Final

from pydantic import Field

from lom.files import NAME_LENGTH
from lom.types import Model

DEFAULT_SLICE: Final = 32
MAX_SLICE: Final = 228
DEFAULT_WINDOW: Final = 6
MAX_WINDOW: Final = 16
DEFAULT_TIMEOUT_MS: Final = 30_000
"""Used when the request leaves receive_timeout at 0 ("from topology")."""


class FileRequest(StrEnum):
    OPEN_TO_SEND = "open_to_send"
    OPEN_TO_RECEIVE = "open_to_receive"
    OPEN_TO_SEND_RA = "open_to_send_ra"
    OPEN_TO_RECEIVE_RA = "open_to_receive_ra"
    DIRECTORY_LOOKUP = "directory_lookup"


class FileStatus(StrEnum):
    XFER_OK = "FS_XFER_OK"
    LOOKUP_OK = "FS_LOOKUP_OK"
    OPEN_FAIL = "FS_OPEN_FAIL"
    LOOKUP_ERR = "FS_LOOKUP_ERR"
    XFER_UNDERWAY = "FS_XFER_UNDERWAY"
    IO_ERR = "FS_IO_ERR"
    TIMEOUT_ERR = "FS_TIMEOUT_ERR"
    WINDOW_ERR = "FS_WINDOW_ERR"
    AUTH_ERR = "FS_AUTH_ERR"
    ACCESS_UNAVAIL = "FS_ACCESS_UNAVAIL"
    SEEK_INVALID = "FS_SEEK_INVALID"
    SEEK_WAIT = "FS_SEEK_WAIT"


class SessionOpen(Model):
    request: FileRequest
    slice_size: Annotated[int, Field(ge=1, le=MAX_SLICE)] = DEFAULT_SLICE
    window: Annotated[int, Field(ge=1, le=MAX_WINDOW)] = DEFAULT_WINDOW
    receive_timeout_ms: Annotated[int, Field(ge=0, le=65535)] = 0
    name: Annotated[
        str | None, Field(min_length=1, max_length=NAME_LENGTH, description="For receive")
    ] = None
    media_type: Annotated[str | None, Field(max_length=100)] = None


class Position(Model):
    """SNVT_file_pos: where a random-access transfer starts, and how many bytes."""

    rw_ptr: Annotated[int, Field(ge=0, le=2**31 - 1)]
    rw_length: Annotated[int, Field(ge=0, le=65535)]


class Ack(Model):
    window: Annotated[int, Field(ge=0)]
    next_packet: Annotated[int, Field(ge=0, description="The window's size when all of it arrived")]


class FileStatusBody(Model):
    """SNVT_file_status, with the session's position."""

    status: FileStatus
    number_of_files: int
    selected_file: int
    name: str | None = None
    size: int
    etag: str | None = None
    session: str | None = None
    request: FileRequest | None = None
    slice_size: int | None = None
    window_size: int | None = None
    window: int | None = None
    next_slice: int | None = None
    rw_ptr: int | None = None
    rw_length: int | None = None
    expires_at: datetime | None = None
