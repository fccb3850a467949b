"""``lom token``: API tokens, made and revoked on the database directly (no server needed)."""

from __future__ import annotations

from typing import Annotated

import typer
from pydantic import ValidationError
from rich.console import Console
from rich.table import Column, Table

from api.cli_common import database, err, fail
from lom.access import Scope, TokenCreate
from lom.errors import LomError, from_validation
from storage.config import get_settings

app = typer.Typer(help="API tokens.", no_args_is_help=True)
out = Console()


@app.command("create")
def create(
    name: Annotated[str, typer.Argument(help="Who or what will hold it")],
    scope: Annotated[
        list[Scope], typer.Option("--scope", "-s", help=f"{', '.join(Scope)}; repeatable")
    ],
    prefix: Annotated[
        list[str] | None, typer.Option("--prefix", help="Only nodes with this id prefix")
    ] = None,
    site: Annotated[
        list[str] | None, typer.Option("--site", help="Only nodes of this site")
    ] = None,
) -> None:
    """Make a token and print it: this is the only time it is shown."""
    try:
        spec = TokenCreate(name=name, scopes=scope, node_prefixes=prefix or [], sites=site or [])
    except ValidationError as exc:
        fail(from_validation(exc))
    from storage import tokens
    from storage.types import utcnow

    with database() as opened, opened.write() as session:
        made = tokens.create(session, spec, utcnow())
    err.print(
        f"token {made.id} ({', '.join(made.scopes)}) for {made.name};"
        " keep it, it is not shown again:"
    )
    print(made.token)


@app.command("list")
def list_(revoked: Annotated[bool, typer.Option(help="Revoked ones too")] = False) -> None:
    """The tokens: id, name, scopes, reach, when made, revoked."""
    from storage import tokens

    with database() as opened, opened.read() as session:
        found = tokens.list_tokens(session, revoked=revoked)
    table = Table("name", "scopes", "reaches", "created", "revoked")
    table.columns.insert(0, Column("id", no_wrap=True, min_width=12))  # copied into revoke
    for t in found:
        reach = ", ".join([f"{p}*" for p in t.node_prefixes] + [f"site {s}" for s in t.sites])
        table.add_row(
            t.id,
            t.name,
            ",".join(t.scopes),
            reach or "every node",
            f"{t.created_at:%Y-%m-%d %H:%M}",
            f"{t.revoked_at:%Y-%m-%d %H:%M}" if t.revoked_at else "",
        )
    out.print(table)


@app.command("revoke")
def revoke(
    token_id: Annotated[str, typer.Argument(help="The token's id (lom token list)")],
) -> None:
    """Revoke a token; servers refuse it within LOM_TOKEN_CACHE_S."""
    from storage import tokens
    from storage.types import utcnow

    try:
        with database() as opened, opened.write() as session:
            tokens.revoke(session, token_id, utcnow())
    except LomError as exc:
        fail(exc)
    err.print(f"revoked {token_id}")


@app.command("first-admin")
def first_admin() -> None:
    """On a server with no tokens at all, make a local admin token and print it (make run)."""
    from storage import tokens
    from storage.types import utcnow

    settings = get_settings()
    with database() as opened, opened.write() as session:
        if tokens.count(session):
            err.print("tokens exist already; `lom token create NAME -s admin` makes another")
            return
        made = tokens.create(
            session, TokenCreate(name="local admin (make run)", scopes=[Scope.admin]), utcnow()
        )
    err.print("the local admin token, shown this once (send it as 'Authorization: Bearer …'):")
    print(made.token)
    err.print(  # one line, never wrapped: it is copied whole
        f"the viewer with it: http://{settings.host}:{settings.port}/viewer/#token={made.token}",
        soft_wrap=True,
        highlight=False,
    )
