"""``lom mesh``: robots' meshes from the database, offline."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from api.cli_common import database, err, fail
from lom.errors import Invalid, LomError
from storage.config import get_settings

app = typer.Typer(help="Robots' meshes and animations.", no_args_is_help=True)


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
    from lom.poses import read_lines
    from sim_bridge import posing
    from storage.files.blobs import BlobStore
    from storage.runtime.loop import robots

    settings = get_settings()
    try:
        with log.open(encoding="utf-8") as lines:
            samples = list(read_lines(lines))
        if not samples:
            raise Invalid(f"{log} holds no samples", loc=("log",))
        with database() as opened, opened.read() as session:
            store = robots.SessionStore(session, BlobStore.from_settings(settings))
            posing.check_samples(store, robot, samples)  # the limits POST .../poses keeps
            samples.sort(key=lambda s: s.t)
            data = posing.animation(store, robot, samples)
    except LomError as exc:
        fail(exc)
    out.write_bytes(data)
    span = samples[-1].t - samples[0].t
    err.print(f"wrote {out}: {len(samples)} samples over {span:.2f} s, {len(data)} bytes")
