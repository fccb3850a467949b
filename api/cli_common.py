"""What every ``lom`` command shares: its error output, and the database it opens.

The command modules import only typer, rich and the settings at their top:
the database, the 3D, plotting and numba libraries are imported by the
commands that use them, so ``lom --help`` and the commands that speak to a
server over HTTP start in a fraction of a second.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, NoReturn

import typer
from rich.console import Console
from rich.markup import escape

from lom.errors import LomError
from storage.config import get_settings

if TYPE_CHECKING:
    from storage.db import Database

err = Console(stderr=True, soft_wrap=True)
"""Messages and errors: never hard-wrapped, so a log or a pipe gets each on one line."""
NOT_MIGRATED_EXIT = 2
"""The exit code of a command whose database has no schema yet."""


def fail(exc: LomError) -> NoReturn:
    """Print a domain error and the fields it names, then exit 1 (every DB command)."""
    from api.problems import field_name

    err.print(f"[red]error:[/red] {escape(exc.message)}")
    for issue in exc.issues[:20]:
        err.print(f"  {escape(field_name(issue.loc))}: {escape(issue.message)}")
    if len(exc.issues) > 20:
        err.print(f"  … and {len(exc.issues) - 20:,} more")
    raise typer.Exit(1)


@contextmanager
def database(*, migrated: bool = True) -> Iterator[Database]:
    """The settings' database, disposed of afterwards.

    With ``migrated`` (every command but ``db upgrade``), one that holds no
    schema yet, or a SQLite file that does not exist, ends the command with
    one line saying to run ``lom db upgrade`` (exit 2), rather than creating
    an empty file and failing on its first table.
    """
    from storage.db import Database, sqlite_file

    settings = get_settings()
    path = sqlite_file(settings.database_url)
    if migrated and path is not None and not path.exists():
        _not_migrated(f"{path} does not exist")
    opened = Database.open(settings)
    try:
        if migrated:
            require_migrated(opened)
        yield opened
    finally:
        opened.dispose()


def require_migrated(opened: Database) -> None:
    """Exit 2 with one line when ``opened`` holds no schema (no revision applied)."""
    from storage import migrate

    with opened.read() as session:
        revision = migrate.applied(session) if migrate.schema_present(session) else None
    if revision is None:
        _not_migrated("it holds no schema")


def _not_migrated(why: str) -> NoReturn:
    url = get_settings().database_url
    err.print(
        f"[red]error:[/red] the database {escape(url)} is not set up ({why}): "
        "run `lom db upgrade` first",
        soft_wrap=True,
    )
    raise typer.Exit(NOT_MIGRATED_EXIT)
