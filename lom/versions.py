"""Ordering of semantic versions (MAJOR.MINOR.PATCH[-pre]); a pre-release sorts first."""

from __future__ import annotations


def sort_key(version: str) -> tuple[int, int, int, int, tuple[tuple[int, int | str], ...]]:
    core, _, pre = version.partition("-")
    major, minor, patch = (int(p) for p in core.split("."))
    parts = (
        tuple((0, int(p)) if p.isascii() and p.isdigit() else (1, p) for p in pre.split("."))
        if pre
        else ()
    )
    return (major, minor, patch, 0 if pre else 1, parts)


def latest(versions: list[str]) -> str:
    return max(versions, key=sort_key)
