"""Who is calling, and may they: the token check, the rate limit and each route's scope.

Two halves, because the fast paths answer before FastAPI routes anything:

* :class:`Authenticate`, ASGI middleware in front of the fast paths, turns
  the ``Authorization: Bearer`` header into a :class:`~lom.access.Principal`
  on ``request.state.principal`` (401 for a bad, revoked or expired token,
  or for no token where reads need one) and applies the caller's rate
  (429 with ``Retry-After``), debiting what a request cost past one
  (``request.state.cost``, api.rate) once it answered.  A caller without a
  token is an :class:`AnonymousCaller` of its address (the socket's, or a
  trusted proxy's X-Forwarded-For): its own smaller rate and quotas
  (``LOM_ANONYMOUS_*``).  It knows nothing of routes.
* :func:`authorize`, the dependency every route declares with its scope
  (``dependencies=[WRITE]``), refuses a caller without that scope (401 when
  anonymous, else 403) or one limited to nodes the path does not name (403;
  a run whose robot it does not reach: the 404 of a missing run).  What
  it reaches is :func:`lom.access.allows`'s to say, here as in the services.

A route that declares no scope fails tests/api/test_auth.py, which walks
the OpenAPI document.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any

import anyio.to_thread
from fastapi import Depends, FastAPI, Request, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer, SecurityScopes
from sqlalchemy.orm import Session
from starlette.types import ASGIApp, Receive, Scope, Send

from api import errors
from api.deps import SAFE_METHODS, services_of
from api.problems import problem
from api.rate import RateLimiter, SharedRate, extra_cost
from lom.access import Act, Principal, RobotRef, allows
from lom.access import Scope as Grant
from lom.errors import Forbidden, LomError, RateLimited, Unauthenticated
from storage import nodes
from storage.config import Settings
from storage.quotas import anonymous_key
from storage.sim_runs import no_run

bearer = HTTPBearer(
    auto_error=False,
    scheme_name="token",
    description="A LOM API token (`lom token create`), as `Authorization: Bearer lom_…`",
)

if TYPE_CHECKING:  # api.services imports this module (through api.mqtt)
    from api.services import Services


def _bearer(scope: Scope) -> str | None:
    """The token of the Authorization header; '' for a header that is not Bearer."""
    for key, value in scope["headers"]:
        if key == b"authorization":
            kind, _, token = value.decode("latin-1").partition(" ")
            return token.strip() if kind.lower() == "bearer" else ""
    return None


@dataclass(frozen=True, slots=True)
class AnonymousCaller(Principal):
    """A caller without a token, known by its address: what it opens, its quotas and its
    rate are that address's, not every anonymous caller's."""

    address: str = "?"
    anonymous_key: str = ""

    @property
    def key(self) -> str:
        return self.anonymous_key


Limiter = RateLimiter | SharedRate


class Authenticate:
    """Sets ``request.state.principal`` for every API request, or answers 401 / 429."""

    def __init__(
        self, app: ASGIApp, prefix: str, *, reads_need_token: bool, limiter: RateLimiter | None
    ) -> None:
        self.app = app
        self.prefix = prefix
        self.reads_need_token = reads_need_token
        self.limiter = limiter
        self.may_read = not reads_need_token
        self._limiters: tuple[Limiter | None, Limiter | None] | None = None
        self._anonymous: dict[str, AnonymousCaller] = {}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket") or not scope["path"].startswith(self.prefix):
            await self.app(scope, receive, send)
            return
        tokens, anonymous = self._limiters or self._build(scope)
        try:
            token = _bearer(scope)
            if token is None and not self.reads_need_token:
                principal: Principal = self._anonymous_at(scope)
                limiter = anonymous
            else:
                principal = await self._principal(token, scope)
                limiter = tokens
            if limiter is not None and (wait := await limiter.take_async(principal.key)):
                raise RateLimited(
                    f"more than {limiter.rate:g} requests a second "
                    f"({'LOM_ANONYMOUS_RATE_PER_S' if limiter is anonymous else 'LOM_RATE_PER_S'})",
                    retry_after_s=wait,
                )
        except LomError as exc:
            await self._refuse(scope, receive, send, exc)
            return
        state = scope.setdefault("state", {})
        state["principal"] = principal
        try:
            await self.app(scope, receive, send)
        finally:
            if limiter is not None and (extra := extra_cost(state)) > 0:
                await limiter.charge_async(principal.key, extra)

    def _anonymous_at(self, scope: Scope) -> AnonymousCaller:
        client = scope.get("client")
        address = str(client[0]) if client else "?"
        found = self._anonymous.get(address)
        if found is None:
            if len(self._anonymous) > 65_536:
                self._anonymous.clear()
            found = AnonymousCaller(
                None,
                "anonymous",
                frozenset({Grant.read}) if self.may_read else frozenset(),
                address=address,
                anonymous_key=anonymous_key(address),
            )
            self._anonymous[address] = found
        return found

    def _build(self, scope: Scope) -> tuple[Limiter | None, Limiter | None]:
        """The token and anonymous limiters, shared through PostgreSQL when the app's
        database is one (and ``LOM_RATE_SYNC_MS`` is not 0), else this process's."""
        settings: Settings = scope["app"].state.settings
        services: Services | None = getattr(scope["app"].state, "services", None)
        database = None if services is None else services.database
        shared = (
            database is not None
            and database.engine.dialect.name == "postgresql"
            and settings.rate_sync_ms > 0
        )

        def limiter(rate: float, burst: int) -> Limiter | None:
            if rate <= 0:
                return None
            if shared and database is not None:
                return SharedRate(database, rate, burst, sync_s=settings.rate_sync_ms / 1000)
            return RateLimiter(rate, burst)

        tokens: Limiter | None = None
        if self.limiter is not None:
            tokens = limiter(self.limiter.rate, self.limiter.burst) if shared else self.limiter
        anonymous = limiter(settings.anonymous_rate_per_s, settings.anonymous_rate_burst)
        self._limiters = (tokens, anonymous)
        return self._limiters

    async def _principal(self, token: str | None, scope: Scope) -> Principal:
        if token is None:  # an anonymous caller where reads need a token too
            raise Unauthenticated("this server needs a token for every request")
        if not token:
            raise Unauthenticated("the Authorization header must be 'Bearer <token>'")
        book = services_of(scope["app"]).tokens
        if (known := book.cached(token)) is not None:
            return known
        return await anyio.to_thread.run_sync(book.check, token)

    async def _refuse(self, scope: Scope, receive: Receive, send: Send, exc: LomError) -> None:
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008, "reason": exc.message[:120]})
            return
        status = errors.status_for(exc)
        response = problem(
            status,
            exc.message,
            kind=type(exc),
            instance=scope["path"],
            headers=errors.headers_for(exc, status),
        )
        await response(scope, receive, send)


def principal_of(request: Request) -> Principal:
    """Who sent ``request``, as the authentication middleware found."""
    principal: Principal = request.scope["state"]["principal"]
    return principal


async def caller(request: Request) -> Principal:
    """The caller as a dependency: on the event loop, so it costs a route no thread hop."""
    return principal_of(request)


async def authorize(
    security_scopes: SecurityScopes,
    request: Request,
    _: Annotated[HTTPAuthorizationCredentials | None, Security(bearer)],
) -> Principal:
    """The caller, if it holds every scope the route declares and reaches its node."""
    principal = principal_of(request)
    for name in security_scopes.scopes:
        demand(principal, Grant(name))
    if principal.limited:
        await _check_reach(request, principal)
    return principal


def demand(principal: Principal, scope: Grant) -> None:
    """Refuse a caller without ``scope``: 401 when it brought no token, else 403."""
    if principal.has(scope):
        return
    if principal.token_id is None:
        raise Unauthenticated(f"this needs a token with the {scope.value!r} scope")
    held = ", ".join(sorted(principal.scopes)) or "none"
    raise Forbidden(f"this needs the {scope.value!r} scope; the token has {held}")


async def _check_reach(request: Request, principal: Principal) -> None:
    params: dict[str, Any] = request.path_params
    if (site := params.get("robot")) is not None:
        principal.require_site(str(site), loc=("robot",))
    if (run_id := params.get("run_id")) is not None:
        robot = await services_of(request.app).runs.robot_of(str(run_id))
        act = Act.read if request.method in SAFE_METHODS else Act.write
        if robot is not None and not allows(principal, act, RobotRef(robot)):
            raise no_run(str(run_id))  # as a missing one: no telling which runs exist
    node_id = params.get("node_id")
    if node_id is None or principal.by_prefix(str(node_id)):
        return
    site = None
    if principal.sites:
        site = await anyio.to_thread.run_sync(_site_of, request, str(node_id))
    principal.require_node(str(node_id), site, loc=("node_id",))


def require_nodes(session: Session, principal: Principal, named: dict[str, str | None]) -> None:
    """Refuse a limited caller any of the nodes ``named`` (by the field that names it)."""
    if not principal.limited:
        return
    found = nodes.reached(session, principal, {n for n in named.values() if n is not None})
    for field, node_id in named.items():
        if node_id is not None and node_id not in found:
            principal.require_node(node_id, None, loc=(field,))  # refused: its message


def _site_of(request: Request, node_id: str) -> str | None:
    with services_of(request.app).database.read() as session:
        return nodes.site_of(session, node_id)


def needs(scope: Grant) -> Any:
    return Security(authorize, scopes=[scope.value])


READ = needs(Grant.read)
WRITE = needs(Grant.write)
SIM = needs(Grant.sim)
REGISTRY = needs(Grant.registry)
ADMIN = needs(Grant.admin)
CallerDep = Annotated[Principal, Depends(caller)]


def document_anonymous_reads(app: FastAPI) -> None:
    """Mark reads as needing no token in OpenAPI (``{}``: no security), when they need none."""
    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = build()
            for ops in schema.get("paths", {}).values():
                for op in ops.values():
                    if op.get("security") == [{bearer.scheme_name: [Grant.read.value]}]:
                        op["security"].append({})
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
