"""HTTP byte ranges (RFC 9110, section 14): parsing, merging, and multipart bodies."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Final

MAX_RANGES: Final = 16
"""More ranges than this (after merging) and the whole file is sent instead."""
_SPEC = re.compile(r"^([0-9]{0,18})-([0-9]{0,18})$")
"""ASCII digits only (``\\d`` takes any script's), and few enough that ``int`` stays cheap."""


@dataclass(frozen=True, slots=True)
class ByteRange:
    start: int
    stop: int
    """Exclusive."""

    def content_range(self, size: int) -> str:
        return f"bytes {self.start}-{self.stop - 1}/{size}"

    @property
    def length(self) -> int:
        return self.stop - self.start


class Unsatisfiable(Exception):
    """No range of the header lies in the file, or the header is malformed."""


def parse(header: str, size: int, max_ranges: int = MAX_RANGES) -> list[ByteRange] | None:
    """The ranges to send, merged and in order; None to send the whole file.

    A unit other than ``bytes`` is ignored, as RFC 9110 allows; so are more
    than ``max_ranges`` ranges (LOM_MAX_RANGES).  A malformed byte-range set, or one of
    which no range starts inside the file, raises :class:`Unsatisfiable`.
    """
    unit, _, specs = header.partition("=")
    if unit.strip().lower() != "bytes":
        return None
    wanted: list[ByteRange] = []
    for raw in specs.split(","):
        match = _SPEC.match(raw.strip())
        if match is None or match.group(1) == match.group(2) == "":
            raise Unsatisfiable(f"malformed range {raw.strip()!r}")
        first, last = match.groups()
        if first == "":
            suffix = int(last)
            if suffix > 0 and size > 0:
                wanted.append(ByteRange(max(size - suffix, 0), size))
            continue
        start = int(first)
        if last != "" and int(last) < start:
            raise Unsatisfiable(f"range {raw.strip()!r} ends before it starts")
        if start < size:
            stop = size if last == "" else min(int(last) + 1, size)
            wanted.append(ByteRange(start, stop))
    if not wanted:
        raise Unsatisfiable("no range starts inside the file")
    merged = _merge(wanted)
    return None if len(merged) > max_ranges else merged


def _merge(ranges: list[ByteRange]) -> list[ByteRange]:
    out: list[ByteRange] = []
    for r in sorted(ranges, key=lambda r: r.start):
        if out and r.start <= out[-1].stop:
            out[-1] = ByteRange(out[-1].start, max(out[-1].stop, r.stop))
        else:
            out.append(r)
    return out


def part_header(boundary: str, media_type: str, r: ByteRange, size: int) -> bytes:
    return (
        f"--{boundary}\r\nContent-Type: {media_type}\r\n"
        f"Content-Range: {r.content_range(size)}\r\n\r\n"
    ).encode()


def closing(boundary: str) -> bytes:
    return f"--{boundary}--\r\n".encode()


def multipart_length(boundary: str, media_type: str, ranges: list[ByteRange], size: int) -> int:
    parts = sum(len(part_header(boundary, media_type, r, size)) + r.length + 2 for r in ranges)
    return parts + len(closing(boundary))
