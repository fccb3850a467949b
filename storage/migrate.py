"""Bring a database's schema up to date with the Alembic migrations shipped in the package."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from alembic import command
from alembic.config import Config
from sqlalchemy import Column, Connection, Engine, MetaData, String, Table, inspect, select
from sqlalchemy.orm import Session

from storage import partitions

MIGRATIONS = Path(__file__).parent / "migrations"
APPLIED = Table("alembic_version", MetaData(), Column("version_num", String(32), primary_key=True))
"""Alembic's own record of the revision applied (its default table): read here, never written."""


def alembic_config(url: str | None = None) -> Config:
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    if url is not None:
        config.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return config


def comparing(dialect: str) -> Callable[[Any, str | None, str, bool, Any], bool]:
    """What a comparison of a ``dialect`` database with the ORM's schema looks at (Alembic's
    ``include_object``): not the points' partitions, which storage.partitions makes as the
    days come, nor an index of an access method only PostgreSQL has (a BRIN) elsewhere."""

    def include(item: Any, name: str | None, kind: str, reflected: bool, other: Any) -> bool:
        table = item.table.name if kind == "index" else name if kind == "table" else None
        if reflected and table is not None and partitions.is_partition(table):
            return False
        if kind == "index" and not reflected and other is None and dialect != "postgresql":
            return item.dialect_options["postgresql"].get("using") is None
        return True

    return include


@contextmanager
def migrating(engine: Engine) -> Iterator[Connection]:
    """A connection of ``engine`` in the transaction that migrations run in.

    On SQLite the foreign keys are not enforced meanwhile, and checked before the
    commit instead.  A migration that alters a table there copies it and drops the
    original (Alembic's batch mode), and with the keys enforced, dropping ``nodes``
    deleted every row that references a node: edges, variables, files and the rest
    (0013's upgrade did, on every database that held nodes).  Migrations that would
    leave a key broken fail, and leave the database as it was.
    """
    with engine.connect() as connection:
        sqlite = connection.dialect.name == "sqlite"
        driver = connection.connection.driver_connection if sqlite else None
        if driver is not None:  # outside any transaction: SQLite ignores the pragma in one
            driver.execute("PRAGMA foreign_keys=OFF")
        try:
            with connection.begin():
                yield connection
                if driver is not None:
                    broken = connection.exec_driver_sql("PRAGMA foreign_key_check").all()
                    if broken:
                        raise RuntimeError(
                            f"{len(broken)} foreign keys would be broken after migrating, "
                            f"as (table, row, referred table, key): {broken[:5]}; "
                            "nothing was changed"
                        )
        finally:
            if driver is not None:  # the pool hands the connection on: as it was made
                driver.execute("PRAGMA foreign_keys=ON")


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Migrate ``engine``'s database to ``revision`` (the newest by default)."""
    config = alembic_config()
    with migrating(engine) as connection:
        config.attributes["connection"] = connection
        command.upgrade(config, revision)


def downgrade(engine: Engine, revision: str) -> None:
    """Take ``engine``'s database back to ``revision``, keeping what that schema holds."""
    config = alembic_config()
    with migrating(engine) as connection:
        config.attributes["connection"] = connection
        command.downgrade(config, revision)


def applied(session: Session) -> str | None:
    """The revision the database is at, read in ``session``: one select, which ``/health``
    also takes as its sign of life (a MigrationContext costs four times as much)."""
    return session.scalar(select(APPLIED.c.version_num))


def schema_present(session: Session) -> bool:
    """Whether the database holds the migrations' own table (``lom db upgrade`` ran)."""
    return inspect(session.connection()).has_table(APPLIED.name, schema=APPLIED.schema)


def head() -> str:
    """The newest revision the migrations reach (what ``lom db upgrade`` goes to)."""
    from alembic.script import ScriptDirectory

    return str(ScriptDirectory.from_config(alembic_config()).get_current_head())


def current(engine: Engine) -> str | None:
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as connection:
        return MigrationContext.configure(connection).get_current_revision()
