"""API tokens: made, listed and revoked in the caller's transaction; checked on every request.

Checking reads the token's record, which would double the work of the
hottest reads, so a :class:`TokenBook` remembers each token it has checked
for ``cache_s`` seconds.  A revocation is an event (storage.events): every
process's book forgets the token when its hub hands the event out, at once
on PostgreSQL; a SQLite process hears another's revocation within its poll,
and ``cache_s`` bounds it in any case.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from datetime import datetime

from sqlalchemy import func, or_, select
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session

from lom import access
from lom.access import Principal, Reach, Scope, TokenCreate, TokenCreated, TokenPublic
from lom.errors import NotFound, Unauthenticated, Unavailable
from storage import events, orm
from storage.db import Database
from storage.types import utcnow

CACHE_ENTRIES = 4096


def _public(row: orm.ApiToken) -> TokenPublic:
    return TokenPublic(
        id=row.id,
        name=row.name,
        scopes=[Scope(s) for s in row.scopes],
        node_prefixes=list(row.node_prefixes),
        sites=list(row.sites),
        created_at=row.created_at,
        expires_at=row.expires_at,
        revoked_at=row.revoked_at,
    )


def create(session: Session, spec: TokenCreate, now: datetime) -> TokenCreated:
    token_id, digest, shown = access.new_token()
    row = orm.ApiToken(
        id=token_id,
        name=spec.name,
        secret_sha256=digest,
        scopes=sorted({s.value for s in spec.scopes}),
        node_prefixes=sorted(set(spec.node_prefixes)),
        sites=sorted(set(spec.sites)),
        created_at=now,
        expires_at=spec.expires_at,
        revoked_at=None,
    )
    session.add(row)
    session.flush()
    return TokenCreated(**_public(row).model_dump(), token=shown)


def list_tokens(session: Session, *, revoked: bool = False) -> list[TokenPublic]:
    query = select(orm.ApiToken).order_by(orm.ApiToken.created_at, orm.ApiToken.id)
    if not revoked:
        query = query.where(orm.ApiToken.revoked_at.is_(None))
    return [_public(r) for r in session.scalars(query)]


def revoke(session: Session, token_id: str, now: datetime) -> TokenPublic:
    row = session.get(orm.ApiToken, token_id)
    if row is None:
        raise NotFound(f"no token {token_id!r}", loc=("token_id",))
    if row.revoked_at is None:
        row.revoked_at = now
        session.flush()
        events.emit(session, events.TOKENS, "revoked", {"token_id": token_id})
    return _public(row)


def count(session: Session) -> int:
    return session.scalar(select(func.count()).select_from(orm.ApiToken)) or 0


def claimed(session: Session, now: datetime) -> Reach:
    """Every node-id prefix and site some live token is limited to: the tenants' namespaces."""
    rows = session.execute(
        select(orm.ApiToken.node_prefixes, orm.ApiToken.sites).where(
            orm.ApiToken.revoked_at.is_(None),
            or_(orm.ApiToken.expires_at.is_(None), orm.ApiToken.expires_at > now),
        )
    )
    prefixes: set[str] = set()
    sites: set[str] = set()
    for token_prefixes, token_sites in rows:
        prefixes.update(token_prefixes)
        sites.update(token_sites)
    return tuple(sorted(prefixes)), tuple(sorted(sites))


def principal_for(session: Session, token: str, now: datetime) -> Principal:
    """The caller ``token`` names; :class:`Unauthenticated` when it names nobody."""
    parsed = access.parse(token)
    if parsed is None:
        raise Unauthenticated("the token is not a LOM token (lom_<id>_<secret>)")
    token_id, secret = parsed
    row = session.get(orm.ApiToken, token_id)
    # one message for every way of being wrong: no oracle for which tokens exist
    if row is None or not access.secret_matches(secret, row.secret_sha256):
        raise Unauthenticated("the token is not known")
    if row.revoked_at is not None:
        raise Unauthenticated("the token has been revoked")
    if row.expires_at is not None and row.expires_at <= now:
        raise Unauthenticated("the token has expired")
    return Principal(
        token_id=row.id,
        name=row.name,
        scopes=access.expand(frozenset(Scope(s) for s in row.scopes)),
        node_prefixes=tuple(row.node_prefixes),
        sites=tuple(row.sites),
        expires_at=row.expires_at,
    )


class TokenBook:
    """Checks tokens for the requests of one process, remembering each for ``cache_s``."""

    def __init__(self, database: Database, *, cache_s: float = 1.0) -> None:
        self.database = database
        self.cache_s = cache_s
        self._known: OrderedDict[str, tuple[Principal, float]] = OrderedDict()
        self._lock = threading.Lock()

    def cached(self, token: str) -> Principal | None:
        """The remembered caller, if still fresh; never touches the database."""
        with self._lock:
            entry = self._known.get(token)
            if entry is None:
                return None
            principal, until = entry
            if time.monotonic() >= until or (
                principal.expires_at is not None and principal.expires_at <= utcnow()
            ):
                del self._known[token]
                return None
            self._known.move_to_end(token)
            return principal

    def check(self, token: str) -> Principal:
        """The caller ``token`` names, from the cache or the database (blocking)."""
        if (found := self.cached(token)) is not None:
            return found
        try:
            with self.database.read() as session:
                principal = principal_for(session, token, utcnow())
        except OperationalError as exc:  # checked ahead of the app's handlers: say 503 here
            raise Unavailable("the token cannot be checked now: the database is busy") from exc
        if self.cache_s > 0:
            with self._lock:
                self._known[token] = (principal, time.monotonic() + self.cache_s)
                while len(self._known) > CACHE_ENTRIES:
                    self._known.popitem(last=False)
        return principal

    def forget(self, token_id: str) -> None:
        with self._lock:
            for token in [t for t, (p, _) in self._known.items() if p.token_id == token_id]:
                del self._known[token]
