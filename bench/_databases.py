"""The databases a benchmark serves: a prepared SQLite copy, or a fresh PostgreSQL schema.

Both hold the ELMA demo and a synthetic building of ``nodes`` nodes
(bench/_site.py), made with the ``lom`` command as a user would.  The SQLite
one is prepared once per size and schema revision and copied for each run
(a run writes to it).
"""

from __future__ import annotations

import os
import secrets
import shutil
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from bench._site import OUT, site_file

BIN = Path(sys.executable).parent
PG_ADMIN = os.environ.get(
    "LOM_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test"
)


def lom(env: dict[str, str], *args: str) -> None:
    subprocess.run(
        [str(BIN / "lom"), *args], env={**os.environ, **env}, check=True, capture_output=True
    )


def prepared(url: str, nodes: int) -> None:
    env = {"LOM_DATABASE_URL": url}
    lom(env, "db", "upgrade")
    lom(env, "seed", "elma")  # first: the seed only fills an empty database
    lom(env, "import", str(site_file(nodes)))


def _head() -> str:
    from storage import migrate

    return migrate.head()


def sqlite_url(nodes: int, work: Path, name: str = "load") -> str:
    """A fresh copy of a cached, prepared SQLite database (the run writes to it)."""
    pristine = OUT / f"{name}-{nodes}-{_head()}.db"
    if not pristine.exists():
        OUT.mkdir(parents=True, exist_ok=True)
        partial = pristine.with_suffix(".partial")
        partial.unlink(missing_ok=True)
        prepared(f"sqlite:///{partial}", nodes)
        partial.rename(pristine)
    served = work / f"{name}.db"
    shutil.copyfile(pristine, served)
    return f"sqlite:///{served}"


def empty_postgres(name: str) -> tuple[str, str]:
    """An empty schema of its own: its URL, and the schema to drop after."""
    schema = f"lom_{name}_{secrets.token_hex(4)}"
    admin = create_engine(PG_ADMIN, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE SCHEMA "{schema}"'))
    admin.dispose()
    url = make_url(PG_ADMIN).update_query_dict({"options": f"-csearch_path={schema}"})
    return url.render_as_string(hide_password=False), schema


def postgres_url(nodes: int, name: str = "load") -> tuple[str, str]:
    """A prepared database in a schema of its own: its URL, and the schema to drop after."""
    url, schema = empty_postgres(name)
    prepared(url, nodes)
    return url, schema


def drop_schema(schema: str) -> None:
    admin = create_engine(PG_ADMIN, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
    admin.dispose()


@contextmanager
def database(backend: str, work: Path, *, nodes: int | None, name: str) -> Iterator[str]:
    """A database of ``backend`` for one run: prepared with ``nodes`` nodes, or (None) only
    an empty schema, and dropped afterwards (PostgreSQL)."""
    if backend == "sqlite":
        yield (
            sqlite_url(nodes, work, name=name)
            if nodes is not None
            else f"sqlite:///{work / f'{name}.db'}"
        )
        return
    url, schema = postgres_url(nodes, name=name) if nodes is not None else empty_postgres(name)
    try:
        yield url
    finally:
        drop_schema(schema)
