"""Who may do what: API tokens, their scopes and the nodes they are limited to.

A token is shown once, when it is made, as ``lom_<id>_<secret>``: the id
finds its record, the secret is kept only as a SHA-256 digest.  The secret
is 256 random bits, so a fast digest is enough (a slow password hash buys
nothing against a search of 2**256 and would cost every request).

Scopes nest: ``admin`` implies every other, ``write`` and ``sim`` imply
``read``.  A token limited to node-id prefixes or sites reaches a node when
either matches; with neither it reaches every node.
"""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from dataclasses import dataclass, field
from datetime import datetime
from enum import StrEnum
from typing import Annotated, Final

from pydantic import AwareDatetime, Field, StringConstraints

from lom.errors import Forbidden
from lom.types import Model, ShortText

TOKEN_PREFIX: Final = "lom_"
ID_HEX: Final = 12
"""Characters of a token's public id (48 bits: unique among any number of tokens kept)."""
SECRET_BYTES: Final = 32
_TOKEN = re.compile(rf"^{TOKEN_PREFIX}([0-9a-f]{{{ID_HEX}}})_([A-Za-z0-9_-]{{43}})$")


class Scope(StrEnum):
    read = "read"
    write = "write"
    sim = "sim"
    """Simulation control: runs, steps, lesions, recorded poses."""
    admin = "admin"
    """The registry's releases, deletes, imports and the tokens themselves."""


IMPLIED: Final[dict[Scope, frozenset[Scope]]] = {
    Scope.read: frozenset({Scope.read}),
    Scope.write: frozenset({Scope.write, Scope.read}),
    Scope.sim: frozenset({Scope.sim, Scope.read}),
    Scope.admin: frozenset(Scope),
}


def expand(scopes: frozenset[Scope]) -> frozenset[Scope]:
    """Every scope the given ones grant."""
    out: set[Scope] = set()
    for s in scopes:
        out |= IMPLIED[s]
    return frozenset(out)


def new_token() -> tuple[str, str, str]:
    """A fresh token: ``(id, secret digest, the token as shown once)``."""
    token_id = secrets.token_hex(ID_HEX // 2)
    secret = secrets.token_urlsafe(SECRET_BYTES)
    return token_id, digest(secret), f"{TOKEN_PREFIX}{token_id}_{secret}"


def digest(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


def parse(token: str) -> tuple[str, str] | None:
    """``(id, secret)`` of a well-formed token, else None."""
    match = _TOKEN.match(token)
    return (match[1], match[2]) if match else None


def secret_matches(secret: str, stored_digest: str) -> bool:
    return hmac.compare_digest(digest(secret), stored_digest)


Reach = tuple[tuple[str, ...], tuple[str, ...]]
"""Node-id prefixes and sites a limited caller reaches."""


@dataclass(frozen=True, slots=True)
class Principal:
    """The caller of one request: a token's grants, or nobody (``token_id`` None)."""

    token_id: str | None
    name: str
    scopes: frozenset[Scope]
    """Already expanded: every scope granted, implied ones included."""
    node_prefixes: tuple[str, ...] = ()
    sites: tuple[str, ...] = ()
    expires_at: datetime | None = field(default=None, compare=False)

    @classmethod
    def anonymous(cls, *, may_read: bool) -> Principal:
        return cls(None, "anonymous", frozenset({Scope.read}) if may_read else frozenset())

    @property
    def limited(self) -> bool:
        return bool(self.node_prefixes or self.sites)

    @property
    def reach(self) -> Reach | None:
        """(node-id prefixes, sites) of a limited caller; None: every node."""
        return (self.node_prefixes, self.sites) if self.limited else None

    @property
    def key(self) -> str:
        """What rate limits and quotas count by."""
        return self.token_id or "anonymous"

    def has(self, scope: Scope) -> bool:
        return scope in self.scopes

    def by_prefix(self, node_id: str) -> bool:
        return not self.limited or node_id.startswith(self.node_prefixes)

    def reaches(self, node_id: str, site: str | None) -> bool:
        """Whether this caller may touch the node ``node_id`` of ``site``."""
        return self.by_prefix(node_id) or (site is not None and site in self.sites)

    def require_node(self, node_id: str, site: str | None, *, loc: tuple[str, ...]) -> None:
        if not self.reaches(node_id, site):
            raise Forbidden(f"this token may not reach node {node_id!r}", loc=loc)

    def require_site(self, site: str, *, loc: tuple[str, ...]) -> None:
        if self.limited and site not in self.sites:
            raise Forbidden(f"this token may not reach site {site!r}", loc=loc)

    def require_unlimited(self, what: str) -> None:
        if self.limited:
            raise Forbidden(f"{what} spans every node; this token is limited to some")


NodePrefix = Annotated[
    str, StringConstraints(pattern=r"^[a-z0-9][a-z0-9._-]{0,127}$"), Field(examples=["bldg-a."])
]


class TokenCreate(Model):
    name: ShortText = Field(description="Who or what holds the token, for the list")
    scopes: Annotated[list[Scope], Field(min_length=1, max_length=4)]
    node_prefixes: Annotated[
        list[NodePrefix], Field(max_length=64, description="Node-id prefixes it reaches")
    ] = []
    sites: Annotated[list[ShortText], Field(max_length=64, description="Sites it reaches")] = []
    expires_at: AwareDatetime | None = None


class TokenPublic(Model):
    id: str
    name: str
    scopes: list[Scope]
    node_prefixes: list[str]
    sites: list[str]
    created_at: datetime
    expires_at: datetime | None
    revoked_at: datetime | None


class TokenCreated(TokenPublic):
    token: str = Field(description="The token itself: shown this once, stored only as a digest")
