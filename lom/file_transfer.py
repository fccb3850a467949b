"""LonMark file transfer, as HTTP resources: requests, statuses and the session body.

The names follow SNVT_file_req (request), SNVT_file_status (status) and
SNVT_file_pos (random-access pointer and length).  A file moves in slices
(32 bytes by default, at most 228 as LonTalk allows) grouped into windows
(6 slices); the receiver acknowledges each window, and a slice shorter than
the slice size, empty when the length is an exact multiple, ends the file.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timedelta
from enum import StrEnum
from typing import Annotated, Final

from pydantic import Field

from lom.errors import Conflict, Gone, Invalid, OutOfRange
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


READS: Final = frozenset({FileRequest.OPEN_TO_SEND, FileRequest.OPEN_TO_SEND_RA})


@dataclass(frozen=True, slots=True)
class SessionState:
    """What a slice read needs of a session: the stored row, without the storage."""

    id: str
    request: FileRequest
    status: FileStatus
    slice_size: int
    window: int
    acked_window: int
    next_slice: int
    rw_ptr: int
    rw_length: int
    receive_timeout_ms: int
    expires_at: datetime


@dataclass(frozen=True, slots=True)
class SliceSpan:
    """Bytes ``start`` to ``stop`` of the file, and the headers that place them."""

    start: int
    stop: int
    number: int
    window: int
    packet: int

    def headers(self, length: int, slice_size: int) -> dict[str, str]:
        out = {
            "Slice-Offset": str(self.start),
            "Slice-Window": str(self.window),
            "Slice-Packet": str(self.packet),
        }
        if length < slice_size:
            out["Slice-Final"] = "?1"
        return out


def check_alive(state: SessionState, now: datetime) -> None:
    if now > state.expires_at:
        raise Gone(
            f"session {state.id} timed out after {state.receive_timeout_ms} ms",
            loc=("session",),
            extra={"file_status": FileStatus.TIMEOUT_ERR},
        )


def renewed_expiry(state: SessionState, now: datetime) -> datetime | None:
    """The new expiry when the receiver was heard from, or None when the old one will do.

    It moves only once half the timeout has gone, so most messages write nothing.
    """
    timeout = timedelta(milliseconds=state.receive_timeout_ms)
    if state.expires_at - now < timeout / 2:
        return now + timeout
    return None


def acknowledgement(
    state: SessionState, window: int, next_packet: int, now: datetime
) -> dict[str, int | datetime]:
    """The columns a receiver's acknowledgement changes (none for a resend of the window).

    ``next_packet`` equal to the window size says the whole window arrived
    and moves the session on to the next; a smaller one asks for the window
    again from that packet.  Either way the receiver was heard from, so the
    timeout may restart.
    """
    check_alive(state, now)
    if window != state.acked_window:
        raise window_error(state, f"window {window} is not the current one")
    if not 0 <= next_packet <= state.window:
        raise Invalid(f"next_packet runs from 0 to {state.window}", loc=("next_packet",))
    changes: dict[str, int | datetime] = {}
    if next_packet == state.window:
        changes["acked_window"] = state.acked_window + 1
    renewed = renewed_expiry(state, now)
    if renewed is not None:
        changes["expires_at"] = renewed
    return changes


def slice_span(state: SessionState, n: int) -> SliceSpan:
    """Where slice ``n`` of a send session lies, or why it may not be read now.

    Slices of the current (unacknowledged) window can be read any number of
    times, which is how a receiver gets a lost one again.
    """
    if state.request not in READS:
        raise Conflict(
            "this session receives; it has no slices to read",
            loc=("n",),
            extra={"file_status": FileStatus.ACCESS_UNAVAIL},
        )
    if state.status == FileStatus.SEEK_WAIT:
        raise Conflict(
            "set the position first (PUT .../position)",
            loc=("n",),
            extra={"file_status": FileStatus.SEEK_WAIT},
        )
    final = state.rw_length // state.slice_size
    if n > final:
        raise OutOfRange(
            f"slice {n} is past the end; the last is {final}",
            loc=("n",),
            extra={"file_status": FileStatus.SEEK_INVALID, "last_slice": final},
        )
    if n // state.window != state.acked_window:
        raise window_error(state, f"slice {n} is outside the current window")
    start = state.rw_ptr + n * state.slice_size
    stop = min(start + state.slice_size, state.rw_ptr + state.rw_length)
    return SliceSpan(start, stop, n, n // state.window, n % state.window)


def window_error(state: SessionState, message: str) -> Conflict:
    """FS_WINDOW_ERR, naming the slice (and byte) the session expects next."""
    expected = state.next_slice if state.request not in READS else state.acked_window * state.window
    return Conflict(
        f"{message}; expected slice {expected}",
        loc=("n",),
        extra={
            "file_status": FileStatus.WINDOW_ERR,
            "expected_slice": expected,
            "expected_offset": state.rw_ptr + expected * state.slice_size,
        },
    )
