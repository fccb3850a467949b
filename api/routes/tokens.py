"""API tokens: made (shown once), listed and revoked, by an admin."""

from __future__ import annotations

from typing import Annotated

from fastapi import Path, Query, Request, Response

from api.auth import ADMIN, CallerDep
from api.deps import SessionDep, services_of
from api.routes import links, location, resource_router
from lom.access import ID_HEX, TokenCreate, TokenCreated, TokenPublic
from storage import tokens
from storage.types import utcnow

router = resource_router(prefix="/tokens", tags=["tokens"])
TokenId = Annotated[str, Path(pattern=rf"^[0-9a-f]{{{ID_HEX}}}$")]


@router.post(
    "",
    status_code=201,
    responses={
        201: {
            "description": "The token, its secret included",
            "links": links("token_id", "revokeToken"),
        }
    },
    dependencies=[ADMIN],
)
def create_token(
    request: Request, session: SessionDep, caller: CallerDep, body: TokenCreate, response: Response
) -> TokenCreated:
    """A new token; its secret is in this answer and nowhere else, ever."""
    caller.require_unlimited("making tokens")  # else a limited admin could mint an unlimited one
    created = tokens.create(session, body, utcnow())
    response.headers["Location"] = location(request, "revoke_token", token_id=created.id)
    response.headers["Cache-Control"] = "no-store"
    return created


@router.get("", dependencies=[ADMIN])
def list_tokens(
    session: SessionDep,
    caller: CallerDep,
    revoked: Annotated[bool, Query(description="Revoked ones too")] = False,
) -> dict[str, list[TokenPublic]]:
    caller.require_unlimited("the tokens")
    return {"items": tokens.list_tokens(session, revoked=revoked)}


@router.delete("/{token_id}", status_code=204, dependencies=[ADMIN])
def revoke_token(
    request: Request, session: SessionDep, caller: CallerDep, token_id: TokenId
) -> Response:
    """Revoke the token: refused from now on here, within LOM_TOKEN_CACHE_S elsewhere."""
    caller.require_unlimited("revoking tokens")
    tokens.revoke(session, token_id, utcnow())
    services_of(request.app).tokens.forget(token_id)
    return Response(status_code=204)
