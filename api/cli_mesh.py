"""``lom mesh``: robots' meshes from the database, offline."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, NoReturn

import typer
from rich.console import Console
from rich.markup import escape

from api.problems import field_name
from lom.errors import Invalid, LomError
from lom.poses import read_lines
from sim_bridge import posing
from storage import robots
from storage.blobs import BlobStore
from storage.config import get_settings
from storage.db import Database

app = typer.Typer(help="Robots' meshes and animations.", no_args_is_help=True)
err = Console(stderr=True)


def fail(exc: LomError) -> NoReturn:
    """Print a domain error and the fields it names, then exit 1 (every DB command)."""
    err.print(f"[red]error:[/red] {escape(exc.message)}")
    for issue in exc.issues[:20]:
        err.print(f"  {escape(field_name(issue.loc))}: {escape(issue.message)}")
    raise typer.Exit(1)


@app.command()
def animate(
    log: Annotated[
        Path, typer.Argument(exists=True, dir_okay=False, help="A pose log (JSON Lines)")
    ],
    out: Annotated[Path, typer.Option(help="The GLB to write")],
    robot: Annotated[
        str, typer.Option(help="The robot's site, whose meshes and joints to use")
    ] = "elma",
) -> None:
    """Turn a recorded pose log into a glTF animation any glTF viewer can replay."""
    settings = get_settings()
    database = Database.open(settings)
    try:
        with log.open(encoding="utf-8") as lines:
            samples = sorted(read_lines(lines), key=lambda s: s.t)
        if not samples:
            raise Invalid(f"{log} holds no samples", loc=("log",))
        with database.read() as session:
            store = robots.SessionStore(session, BlobStore.from_settings(settings))
            data = posing.animation(store, robot, samples)
    except LomError as exc:
        fail(exc)
    finally:
        database.dispose()
    out.write_bytes(data)
    span = samples[-1].t - samples[0].t
    err.print(f"wrote {out}: {len(samples)} samples over {span:.2f} s, {len(data)} bytes")
