"""Calls to a run's leader through the event log: ``control/<run>``, answered on ``reply/<key>``.

A leader's domain error travels as its class name, message and issues, and
is raised again, the same, where the call came in.

Each call carries an idempotency key (the ``reply`` key).  For the ops that
change a run (``KEYED``), the leader writes the reply in the transaction
that saves the op's effect, so the reply is in the event log exactly when
the effect is in the database: a leader (this one or the next) asked again
with that key answers from the log and does not do the op again.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Any

from lom import errors
from lom.errors import Issue, LomError, Unavailable

CONTROL = "control/"
REPLY = "reply/"


class RunOp(StrEnum):
    """What a caller may ask of a run; forwarded as the control entry's kind."""

    start = "start"
    pause = "pause"
    stop = "stop"
    step = "step"
    delete = "delete"
    bandwidth = "bandwidth"


OPS = frozenset(RunOp)
KEYED = frozenset({RunOp.start, RunOp.pause, RunOp.stop, RunOp.step})
"""The ops answered once per key: a repeat gets the stored answer."""


class Answer:
    """The idempotency key of a call in hand, and whether its reply is written yet."""

    def __init__(self, key: str) -> None:
        self.key = key
        self.stored = False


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
