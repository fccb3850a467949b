"""Domain errors.

Every error the domain or a service raises on purpose is one of these, so the
API maps them to responses in one place (``api/errors.py``)::

    LomError
    ├── NotFound                 a node, device type, artefact, tag ... does not exist
    ├── Invalid                  a value breaks a rule the schema alone cannot express
    │   ├── Malformed            the body is not JSON at all
    │   ├── BadRequest           a protocol header that cannot be used (tus: 400)
    │   ├── LimitExceeded        more network variables than the device type allows
    │   ├── UnresolvedReference  an edge, connection or perf:// reference points nowhere
    │   ├── NoRoute              no route under the constraints (names those that cut it off)
    │   └── OverBudget           a request needing more work than a setting allows (ask less)
    ├── Conflict                 the request clashes with what is stored
    │   ├── Duplicate            an id, neuron id, feature guid or version already taken
    │   ├── ReadOnly             an output network variable, a released artefact
    │   └── InUse                deleting a node that other nodes still point to
    ├── PreconditionFailed       If-Match or a body ``revision`` is stale
    ├── Gone                     a transfer session timed out
    ├── OutOfRange               a seek or slice past the end of a file
    ├── TooLarge                 a slice or file over its limit
    ├── ChecksumMismatch         a tus chunk whose Upload-Checksum does not match
    ├── Unauthenticated          no token where one is needed, or one that is bad or revoked
    ├── Forbidden                the token lacks the scope, or may not reach the node
    ├── TooMany                  a per-token quota: open transfers, agent jobs, runs
    │   └── RateLimited          requests faster than the token's rate (says when to retry)
    └── Unavailable              the store is busy now (a retry may well succeed)
        ├── OutOfTime            a request that ran past its wall-time limit (load-dependent)
        └── Cancelled            the client went away, so its work was stopped

Each error carries one or more :class:`Issue` values naming the offending
field as a path into the request body, e.g. ``("lom", "adjacency", "edges", 2, "to")``,
or, when its :data:`Part` says so, a query parameter or a header by its name.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import ValidationError

Loc = tuple[str | int, ...]
Part = Literal["body", "query", "header", "path"]
"""Where in a request a field is (OpenAPI's ``in``, and the body)."""


@dataclass(frozen=True, slots=True)
class Issue:
    """One offending field: where it is and what is wrong with it."""

    loc: Loc
    message: str
    part: Part = "body"


class LomError(Exception):
    """Base of every deliberate domain error.

    Each kind is a problem type of its own: its ``title`` is the problem's, the same
    for every occurrence, and its ``slug`` (the class name in kebab case) names its
    documentation (RFC 9457 section 3.1.1: a ``type`` URI of the server's own).
    """

    title = "LOM error"
    slug = "lom-error"

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "slug" not in cls.__dict__:
            cls.slug = re.sub(r"(?<!^)(?=[A-Z])", "-", cls.__name__).lower()

    def __init__(
        self,
        message: str,
        *,
        loc: Loc = (),
        part: Part = "body",
        issues: Sequence[Issue] = (),
        extra: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(message)
        self.message = message
        self.issues: tuple[Issue, ...] = tuple(issues) or (
            (Issue(loc, message, part),) if loc else ()
        )
        self.extra: dict[str, Any] = extra or {}
        """Further members for the problem body (a LonMark file status, an expected offset)."""

    def renamed(self, rename: Callable[[Loc], Loc]) -> LomError:
        """The same error with every issue's path as ``rename`` makes it."""
        issues = [Issue(rename(i.loc), i.message, i.part) for i in self.issues]
        return type(self)(self.message, issues=issues)

    def at(self, prefix: Loc) -> LomError:
        """The same error with every issue's path under ``prefix`` (a list item, say)."""
        moved = [Issue((*prefix, *i.loc), i.message, i.part) for i in self.issues] or [
            Issue(prefix, self.message)
        ]
        return type(self)(self.message, issues=moved)


def kinds() -> dict[str, type[LomError]]:
    """Every kind of :class:`LomError` (not the base), by its ``slug``."""
    found: dict[str, type[LomError]] = {}
    waiting: list[type[LomError]] = list(LomError.__subclasses__())
    while waiting:
        kind = waiting.pop()
        found[kind.slug] = kind
        waiting.extend(kind.__subclasses__())
    return dict(sorted(found.items()))


def from_validation(exc: ValidationError, prefix: Loc = ()) -> Invalid:
    """A pydantic error as an :class:`Invalid` whose paths start at ``prefix``."""
    issues = [Issue((*prefix, *e["loc"]), e["msg"]) for e in exc.errors()]
    return Invalid(issues[0].message if issues else str(exc), issues=issues)


class NotFound(LomError):
    """A node, device type, artefact, tag ... does not exist."""

    title = "Not found"


class Invalid(LomError):
    """A value breaks a rule the schema alone cannot express."""

    title = "Invalid value"


class Malformed(Invalid):
    """The body is not JSON at all."""

    title = "Malformed JSON"


class BadRequest(Invalid):
    """A protocol header that cannot be used (tus: 400)."""

    title = "Bad request"


class LimitExceeded(Invalid):
    """More network variables than the device type allows."""

    title = "Limit exceeded"


class UnresolvedReference(Invalid):
    """An edge, connection or perf:// reference points nowhere."""

    title = "Unresolved reference"


class NoRoute(Invalid):
    """No route under the constraints (names those that cut it off)."""

    title = "No route"


class OverBudget(Invalid):
    """More work than a setting allows: the same request fails alike anywhere, so ask less.

    Its ``extra`` names the setting (``limit``) and the parameters to lower (``lower``).
    """

    title = "Over budget"


class Conflict(LomError):
    """The request clashes with what is stored."""

    title = "Conflict"


class Duplicate(Conflict):
    """An id, neuron id, feature guid or version already taken."""

    title = "Already exists"


class ReadOnly(Conflict):
    """An output network variable, a released artefact."""

    title = "Read-only"


class InUse(Conflict):
    """Deleting a node that other nodes still point to."""

    title = "In use"


class PreconditionFailed(LomError):
    """If-Match or a body ``revision`` is stale."""

    title = "Precondition failed"


class Gone(LomError):
    """A transfer session timed out."""

    title = "Gone"


class OutOfRange(LomError):
    """A seek or slice past the end of a file."""

    title = "Range not satisfiable"


class TooLarge(LomError):
    """A slice or file over its limit."""

    title = "Content too large"


class ChecksumMismatch(LomError):
    """A tus chunk whose Upload-Checksum does not match."""

    title = "Checksum mismatch"


class Unauthenticated(LomError):
    """No token where one is needed, or one that is bad or revoked."""

    title = "Unauthorized"


class Forbidden(LomError):
    """The token lacks the scope, or may not reach the node."""

    title = "Forbidden"


class TooMany(LomError):
    """A per-token quota: open transfers, agent jobs, runs."""

    title = "Too many requests"


class RateLimited(TooMany):
    """Requests faster than the token's rate (says when to retry)."""

    def __init__(self, message: str, *, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class Unavailable(LomError):
    """The store is busy now (a retry may well succeed)."""

    title = "Service Unavailable"


class OutOfTime(Unavailable):
    """Past a wall-time limit: it depends on the load, so the same request may pass later."""

    title = "Out of time"


class Cancelled(Unavailable):
    """The client disconnected and its work was stopped (nobody reads the answer)."""

    title = "Cancelled"
