"""The ``lom`` command: serve, migrate, seed, import, export and look at nodes."""

from __future__ import annotations

import json
import sys
from importlib.metadata import version
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    SpinnerColumn,
    TaskID,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
)
from rich.table import Table

from api.cli_common import database, err, fail
from api.cli_files import app as files_app
from api.cli_mesh import app as mesh_app
from api.cli_routes import agent_app, route
from api.cli_series import series
from api.cli_sim import app as sim_app
from api.cli_tokens import app as token_app
from lom.errors import LomError
from storage.config import get_settings

DISTRIBUTION = "lom-server"
app = typer.Typer(
    help="LOM server: Local Object Models of control-network nodes.", no_args_is_help=True
)
db_app = typer.Typer(help="Database schema.", no_args_is_help=True)
seed_app = typer.Typer(help="Demo data.", no_args_is_help=True)
nodes_app = typer.Typer(help="Look at nodes.", no_args_is_help=True)
app.add_typer(db_app, name="db")
app.add_typer(seed_app, name="seed")
app.add_typer(nodes_app, name="nodes")
app.add_typer(files_app, name="files")
app.add_typer(mesh_app, name="mesh")
app.add_typer(sim_app, name="sim")
app.add_typer(agent_app, name="agent")
app.add_typer(token_app, name="token")
app.command("route")(route)
app.command("series")(series)


def _version(asked: bool) -> None:
    if asked:
        typer.echo(f"lom {version(DISTRIBUTION)}")
        raise typer.Exit


@app.callback()
def main(
    show_version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """LOM server: Local Object Models of control-network nodes."""


@app.command()
def serve(
    host: Annotated[str | None, typer.Option(help="Defaults to LOM_HOST")] = None,
    port: Annotated[int | None, typer.Option(help="Defaults to LOM_PORT")] = None,
    workers: Annotated[int, typer.Option(min=1)] = 1,
) -> None:
    """Serve the API (OpenAPI docs at /docs).

    A database that answers but holds no schema stops it at once, saying to
    run ``lom db upgrade``; one that does not answer yet is waited for (the
    API answers 503 meanwhile).
    """
    from sqlalchemy.exc import OperationalError

    from api import logs, server

    settings = get_settings()
    try:
        with database():  # exits when not migrated
            pass
    except OperationalError:
        pass  # away: the server starts, answers 503 and connects when it comes
    config = logs.logging_config(settings.log_format, access_log=settings.access_log)
    server.run(server.build(settings, host=host, port=port, workers=workers, log_config=config))


@db_app.command("upgrade")
def db_upgrade(revision: Annotated[str, typer.Argument()] = "head") -> None:
    """Apply the migrations up to REVISION (the newest by default)."""
    from alembic.util import CommandError

    from storage import migrate

    with database(migrated=False) as opened:
        try:
            migrate.upgrade(opened.engine, revision)
        except CommandError as exc:  # alembic's word for a revision it does not know
            err.print(f"[red]lom db upgrade: {exc} (the newest is {migrate.head()})[/red]")
            raise typer.Exit(2) from None
        err.print(f"database at revision {migrate.current(opened.engine)}")


@seed_app.command("elma")
def seed_elma(
    force: Annotated[bool, typer.Option(help="Seed even if the database holds nodes")] = False,
    robots: Annotated[
        int, typer.Option(min=1, max=255, help="Robots: elma, then elma-2, elma-3 ...")
    ] = 1,
) -> None:
    """Register ELMA's device types and nodes and the laboratory building (empty database only)."""
    from sim_bridge.seed import seed, seed_copies
    from storage.files.blobs import BlobStore

    blobs = BlobStore.from_settings(get_settings())
    try:
        with database() as opened, opened.write() as session:
            report = seed(session, blobs, only_if_empty=not force)
            copies = seed_copies(session, blobs, robots) if report is not None else []
    except LomError as exc:
        fail(exc)
    if report is None:
        err.print("database already holds nodes; nothing seeded")
    else:
        err.print(
            f"seeded {report.nodes_created} nodes and {report.device_type_versions} device types"
            + (f", and {len(copies)} more robots ({copies[0]} to {copies[-1]})" if copies else "")
        )


class BarProgress:
    """An import's phases as rich progress bars on stderr: a bar with a count and a
    percentage where the phase knows its size, a spinner where it does not."""

    def __init__(self) -> None:
        self.bars = Progress(
            SpinnerColumn(),
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TaskProgressColumn(),
            TimeElapsedColumn(),
            console=err,
        )
        self.task: TaskID | None = None

    def __enter__(self) -> BarProgress:
        self.bars.__enter__()
        return self

    def __exit__(self, kind: type[BaseException] | None, *rest: object) -> None:
        if kind is None:  # a phase a failure cut short stays as far as it got
            self._done()
        self.bars.__exit__(None, None, None)

    def phase(self, name: str, total: int | None) -> None:
        self._done()
        self.task = self.bars.add_task(name, total=total)

    def advance(self, done: int) -> None:
        if self.task is not None:
            self.bars.advance(self.task, done)

    def _done(self) -> None:
        """The phase running is over: a spinner's stops (shown as done)."""
        task = next((t for t in self.bars.tasks if t.id == self.task), None)
        if task is not None and task.total is None:
            self.bars.update(task.id, total=1, completed=1)


@app.command("import")
def import_file(
    file: Annotated[Path, typer.Argument(exists=True, dir_okay=False, help="A JSON bundle")],
    upsert: Annotated[
        bool, typer.Option(help="Replace nodes that exist instead of failing")
    ] = False,
) -> None:
    """Import a bundle {"nodes": [...], "device_types": [...]}, all or nothing."""
    from storage import bundle
    from storage.bundle_reader import read_bundle

    try:
        with BarProgress() as progress, database() as opened, opened.write() as session:
            progress.phase(f"parsing {file.name}", None)
            device_types, items = read_bundle(file.read_bytes())
            report = bundle.import_bundle(
                session,
                device_types,
                items,
                mode="upsert" if upsert else "create",
                progress=progress,
            )
            progress.phase("committing", None)
    except LomError as exc:
        fail(exc)
    err.print(report.model_dump_json(indent=2))


@app.command("export")
def export(
    output: Annotated[
        Path | None, typer.Option("--output", "-o", help="File; stdout if left out")
    ] = None,
) -> None:
    """Write every device type and node as one JSON document."""
    from storage import bundle

    target = output.open("wb") if output else sys.stdout.buffer
    try:
        with database() as opened:
            for chunk in bundle.export_stream(opened):
                target.write(chunk)
    finally:
        if output:
            target.close()


@nodes_app.command("list")
def nodes_list(
    limit: Annotated[int, typer.Option(min=1, max=1000)] = 50,
    kind: Annotated[str | None, typer.Option()] = None,
    device_type: Annotated[str | None, typer.Option()] = None,
    name_prefix: Annotated[str | None, typer.Option()] = None,
) -> None:
    """A table of nodes."""
    from storage import nodes

    with database() as opened, opened.read() as session:
        page = nodes.list_nodes(
            session,
            nodes.NodeFilters(kind=kind, device_type=device_type, name_prefix=name_prefix),
            limit=limit,
            cursor=None,
        )
    table = Table("id", "name", "kind", "device type", "revision")
    for n in page.items:
        dt = f"{n.device_type}@{n.device_type_version}" if n.device_type else ""
        table.add_row(n.id, n.name, n.kind or "", dt, str(n.revision))
    Console().print(table)


@nodes_app.command("show")
def nodes_show(node_id: str) -> None:
    """One node's document, as GET /api/v1/nodes/ID returns it."""
    from storage import nodes

    try:
        with database() as opened, opened.read() as session:
            found = nodes.document(session, node_id)
    except LomError as exc:
        fail(exc)
    typer.echo(json.dumps(json.loads(found.body), indent=2))


@app.command()
def status(
    server: Annotated[
        str | None, typer.Option(help="Base URL; defaults to LOM_HOST:LOM_PORT")
    ] = None,
    token: Annotated[
        str | None, typer.Option(envvar="LOM_TOKEN", show_envvar=True, help="API token")
    ] = None,
) -> None:
    """A running server's health (GET /api/v1/health), with what it has lost or merged.

    The counters are those of the process that answered (``losses.process``).
    Exits 1 when that process lost frames or messages, 2 when it does not answer.
    """
    import httpx

    settings = get_settings()
    base = (server or f"http://{settings.host}:{settings.port}").rstrip("/")
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    try:
        answer = httpx.get(f"{base}/api/v1/health", headers=headers, timeout=30)
    except httpx.TransportError as exc:
        err.print(f"[red]{base} does not answer: {exc}[/red]")
        raise typer.Exit(2) from None
    if answer.is_error:
        err.print(f"[red]{answer.status_code}: {answer.text}[/red]")
        raise typer.Exit(2)
    body = answer.json()
    typer.echo(json.dumps(body, indent=2))
    losses = body.get("losses") or {}
    if losses.get("frames_lost") or losses.get("mqtt_outbox_dropped"):
        raise typer.Exit(1)
