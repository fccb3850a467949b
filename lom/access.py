"""Who may do what: API tokens, their scopes and the nodes they are limited to.

A token is shown once, when it is made, as ``lom_<id>_<secret>``: the id
finds its record, the secret is kept only as a SHA-256 digest.  The secret
is 256 random bits, so a fast digest is enough (a slow password hash buys
nothing against a search of 2**256 and would cost every request).

Scopes nest: ``admin`` implies every other, ``write``, ``report``, ``sim``
and ``registry`` imply ``read``.  ``write`` sets inputs; ``report`` reports
outputs, as a device or its gateway does: neither implies the other.  A
token limited to node-id prefixes or sites reaches a node when either
matches; with neither it reaches every node.

Whether a caller may touch a thing is decided here, by :func:`allows`, and
nowhere else.  Scopes say what kind of act a token may do (a route declares
one); reach says on what:

* a node, and whatever a node holds (its variables, features, tags, files,
  the far ends of its edges and connections), by the node's id and site;
* a robot (its runs, poses, scene, experiments), by its site;
* a transfer session, a tus upload or an agent job, by the token that
  opened it: nobody else's, whatever their scopes;
* what spans every node (the device-type registry, the tokens, a whole
  export or import), by an unlimited token only.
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

from lom.errors import Forbidden, NotFound
from lom.types import Model, ShortText

TOKEN_PREFIX: Final = "lom_"
ID_HEX: Final = 12
"""Characters of a token's public id (48 bits: unique among any number of tokens kept)."""
SECRET_BYTES: Final = 32
_TOKEN = re.compile(rf"^{TOKEN_PREFIX}([0-9a-f]{{{ID_HEX}}})_([A-Za-z0-9_-]{{43}})$")


class Scope(StrEnum):
    read = "read"
    write = "write"
    report = "report"
    """Reporting the outputs of the nodes a token reaches: a device's, or its gateway's."""
    sim = "sim"
    """Simulation control: runs, steps, lesions, recorded poses."""
    registry = "registry"
    """The device-type registry: types, their draft templates and performance artefacts."""
    admin = "admin"
    """The registry's releases, deletes, imports and the tokens themselves."""


IMPLIED: Final[dict[Scope, frozenset[Scope]]] = {
    Scope.read: frozenset({Scope.read}),
    Scope.write: frozenset({Scope.write, Scope.read}),
    Scope.report: frozenset({Scope.report, Scope.read}),
    Scope.sim: frozenset({Scope.sim, Scope.read}),
    Scope.registry: frozenset({Scope.registry, Scope.read}),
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


class Act(StrEnum):
    """What a caller would do to a target (the scope for it is the route's to demand)."""

    read = "read"
    write = "write"


@dataclass(frozen=True, slots=True)
class NodeRef:
    """A node, or anything a node holds: reached by the node's id and site."""

    id: str
    site: str | None


@dataclass(frozen=True, slots=True)
class RobotRef:
    """A robot: its runs, recorded poses, scene and experiments.  Its nodes are its site."""

    robot: str


@dataclass(frozen=True, slots=True)
class OwnedRef:
    """A transfer session, a tus upload or an agent job, by the token that opened it.

    ``owner`` is the opener's :attr:`Principal.key`: its token id, or
    ``"anonymous"``, whose own proof is the unguessable id in its URL.
    """

    owner: str


class Spanning(StrEnum):
    """What spans every node: only a caller that reaches every node touches it."""

    registry = "registry"
    """Device types and their templates: every node made from one carries it."""
    tokens = "tokens"
    bundle = "bundle"
    """A whole export or import."""


READ_SPANNING: Final = frozenset({Spanning.registry})
"""Spanning things a limited caller may still read (the registry is the same for all)."""

Target = NodeRef | RobotRef | OwnedRef | Spanning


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
        """What rate limits and quotas count by, and what owns what it opens."""
        return self.token_id or "anonymous"

    def has(self, scope: Scope) -> bool:
        return scope in self.scopes

    def by_prefix(self, node_id: str) -> bool:
        """Whether the id alone puts the node within reach (no site to look up)."""
        return allows(self, Act.read, NodeRef(node_id, None))

    def require_node(self, node_id: str, site: str | None, *, loc: tuple[str, ...]) -> None:
        if not allows(self, Act.write, NodeRef(node_id, site)):
            raise Forbidden(f"this token may not reach node {node_id!r}", loc=loc)

    def require_site(self, site: str, *, loc: tuple[str, ...]) -> None:
        if not allows(self, Act.write, RobotRef(site)):
            raise Forbidden(f"this token may not reach site {site!r}", loc=loc)

    def require_unlimited(self, what: str, spanning: Spanning = Spanning.tokens) -> None:
        if not allows(self, Act.write, spanning):
            raise Forbidden(f"{what} spans every node; this token is limited to some")

    def require_owner(self, owner: str, missing: NotFound) -> None:
        """Refuse what another caller opened exactly as if it did not exist (``missing``)."""
        if not allows(self, Act.write, OwnedRef(owner)):
            raise missing


SYSTEM: Final = Principal("server", "the server", frozenset(Scope))
"""The server acting on its own (a simulation's frames, a seed, an import's own saves).

Its key, ``server``, is no token's (theirs are hex) and not ``anonymous``: what
it opens is nobody else's."""


def allows(principal: Principal, act: Act, target: Target) -> bool:
    """Whether ``principal`` may ``act`` on ``target``: the one decision every path asks.

    Owned things are their owner's alone; anything else is open to a caller
    limited to nothing (the route has checked its scope), and to a limited
    one as its kind says.
    """
    match target:
        case OwnedRef(owner=owner):
            return principal.key == owner
        case _ if not principal.limited:
            return True
        case NodeRef(id=node_id, site=site):
            return node_id.startswith(principal.node_prefixes) or (
                site is not None and site in principal.sites
            )
        case RobotRef(robot=robot):
            return robot in principal.sites
        case Spanning():
            return act is Act.read and target in READ_SPANNING
    raise TypeError(f"no rule for {target!r}")


def may_place(
    principal: Principal, target: NodeRef, claimed: Reach, *, moving: bool, site_held: bool
) -> bool:
    """Whether ``principal`` may put a node at ``target``: make it, or move it to that site.

    A node is seen by every token whose prefix its id has and every token
    whose site it is in.  A limited caller places one only where it reaches
    it, and not where another tenant would see it unasked: a new id in a
    prefix of another's token (``claimed``), unless the caller holds that
    prefix too; a site another's token is limited to, or that already holds
    nodes the caller does not reach (``site_held``: a robot's, another
    tenant's), unless the caller is limited to that site itself.
    """
    if not principal.limited:
        return True
    if not allows(principal, Act.write, target):
        return False
    prefixes, sites = claimed
    by_id = allows(principal, Act.write, NodeRef(target.id, None))
    if not moving and not by_id and target.id.startswith(prefixes):
        return False
    if target.site is None or target.site in principal.sites:
        return True
    return target.site not in sites and not site_held


NodePrefix = Annotated[
    str, StringConstraints(pattern=r"^[a-z0-9][a-z0-9._-]{0,127}$"), Field(examples=["bldg-a."])
]


class TokenCreate(Model):
    name: ShortText = Field(description="Who or what holds the token, for the list")
    scopes: Annotated[list[Scope], Field(min_length=1, max_length=len(Scope))]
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
