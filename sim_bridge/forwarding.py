"""Calls to a run's leader through the event log: ``control/<run>``, answered on ``reply/<key>``.

A leader's domain error travels as its class name, message and issues, and
is raised again, the same, where the call came in.
"""

from __future__ import annotations

from typing import Any

from lom import errors
from lom.errors import Issue, LomError, Unavailable

CONTROL = "control/"
REPLY = "reply/"
OPS = frozenset({"start", "pause", "stop", "step", "delete", "bandwidth"})


def error_data(exc: LomError) -> dict[str, Any]:
    """``exc`` as a reply carries it."""
    return {
        "type": type(exc).__name__,
        "message": exc.message,
        "issues": [[list(i.loc), i.message] for i in exc.issues],
    }


def rebuilt(error: dict[str, Any]) -> LomError:
    """The leader's error, raised again where the call came in."""
    kind = getattr(errors, str(error.get("type")), None)
    if not (isinstance(kind, type) and issubclass(kind, LomError)) or kind is errors.RateLimited:
        kind = Unavailable
    issues = [Issue(tuple(loc), message) for loc, message in error.get("issues", ())]
    return kind(str(error.get("message")), issues=issues)
