"""The SQLite database ``lom serve`` reads the building from, cached under var/bench/.

Migrated by ``lom db upgrade``, then filled directly with the rows ``lom import``
would write (rendered in forked worker processes, written in one transaction),
and checked against the building.  A cached file is keyed by size, seed and
schema (alembic's head, the shape of a rendered node, ``FORMAT``).
"""

from __future__ import annotations

import hashlib
import multiprocessing
import os
import sqlite3
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from bench._routing.building import Building, declared, node_create, owned_edges
from bench._servers import BIN, ROOT
from bench._site import imported_rows

CACHE = ROOT / "var" / "bench"
FORMAT = 1
"""Bump when the generator or the rows it writes change: cached databases are keyed by it."""

_BUILDING: Building | None = None
"""The building the render workers inherit (fork)."""
_OWNED: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None


def _render(span: tuple[int, int, Any]) -> tuple[list[dict[str, Any]], ...]:
    """Node, history and edge rows for nodes ``start..stop``, as ``lom import`` builds them."""
    from lom import rules
    from lom.control import NEURON_NV_LIMIT
    from lom.node import NodeCreate

    start, stop, now = span
    assert _BUILDING is not None
    assert _OWNED is not None
    b = _BUILDING
    node_rows, history, edges = [], [], []
    for i in range(start, stop):
        node = NodeCreate.model_validate(node_create(b, i, declared(b, i, _OWNED)))
        rules.check_node(node, nv_limit=NEURON_NV_LIMIT)
        node_row, entry, node_edges = imported_rows(node, i + 1, now)
        node_rows.append(node_row)
        history.append(entry)
        edges += node_edges
    return node_rows, history, edges


def schema_key() -> str:
    """Alembic's head and the shape of a rendered node: a cached database must match both."""
    from lom.node import NodePublic
    from storage import migrate
    from storage.nodes import rows

    head = migrate.head()
    at = datetime(2000, 1, 1, tzinfo=UTC)
    probe = NodePublic.model_validate(
        {
            "id": "probe",
            "name": "Probe",
            "revision": 1,
            "created_at": at,
            "updated_at": at,
            "lom": {"adjacency": {"edges": [{"to": "probe", "difficulty": 1.0}]}},
        }
    )
    shape = rows.render(probe)[0].decode()
    digest = hashlib.sha1(f"{head}|{shape}|{FORMAT}".encode()).hexdigest()[:10]
    return f"{head}-{digest}"


def database(b: Building, seed: int, rebuild: bool) -> tuple[Path, float | None]:
    """The cached database of the building (built when missing), and the seconds a build took."""
    path = CACHE / f"routes-{b.n}-s{seed}-{schema_key()}.db"
    if path.exists() and not rebuild:
        return path, None
    CACHE.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".part")
    for stale in (partial, Path(f"{partial}-wal"), Path(f"{partial}-shm")):
        stale.unlink(missing_ok=True)
    started = time.perf_counter()
    env = {**os.environ, "LOM_DATABASE_URL": f"sqlite:///{partial}"}
    subprocess.run(
        [str(BIN / "lom"), "db", "upgrade"], env=env, check=True, capture_output=True, cwd=CACHE
    )
    fill(partial, b)
    check_rows(partial, b)
    with sqlite3.connect(partial) as con:
        con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    con.close()
    Path(f"{partial}-wal").unlink(missing_ok=True)
    Path(f"{partial}-shm").unlink(missing_ok=True)
    os.replace(partial, path)
    return path, time.perf_counter() - started


def progress(text: str) -> None:
    if sys.stdout.isatty():
        print(f"\r  {text:60s}\r", end="", flush=True)


def fill(path: Path, b: Building) -> None:
    """Insert the nodes, their history and edges in one transaction, as ``lom import`` does."""
    global _BUILDING, _OWNED
    from storage import orm
    from storage.config import Settings
    from storage.db import Database
    from storage.nodes import adjacency, rows
    from storage.types import utcnow

    _BUILDING, _OWNED = b, owned_edges(b)
    now = utcnow()
    chunk = 10_000
    spans = [(s, min(s + chunk, b.n), now) for s in range(0, b.n, chunk)]
    database = Database.open(Settings(database_url=f"sqlite:///{path}"))
    try:
        fork = multiprocessing.get_context("fork")  # the workers inherit the building
        with (
            ProcessPoolExecutor(os.cpu_count() or 2, mp_context=fork) as pool,
            database.write() as s,
        ):
            assert rows.allocate_pks(s, orm.Node, b.n)[:1] == [1], "the database is not empty"
            edges: list[dict[str, Any]] = []
            for done, (node_rows, history, edge_rows) in enumerate(pool.map(_render, spans)):
                rows.insert_nodes(s, node_rows)
                rows.insert_rows(s, orm.HistoryEntry, history)
                edges += edge_rows
                progress(f"writing {b.n:,} nodes: {min(1, (done + 1) * chunk / b.n):4.0%}")
            progress(f"writing {len(edges):,} edges")
            rows.insert_rows(s, orm.Edge, edges)
            adjacency.bump(s, adjacency.WHOLE_GRAPH)
            progress("")
    finally:
        database.dispose()
        _BUILDING = _OWNED = None


def check_rows(path: Path, b: Building, samples: int = 25) -> None:
    """Sampled nodes' cached documents say what their rows say; every edge leads to a node."""
    import orjson
    from sqlalchemy import func, select

    from storage import orm
    from storage.config import Settings
    from storage.db import Database
    from storage.nodes import rows

    database = Database.open(Settings(database_url=f"sqlite:///{path}"))
    try:
        with database.read() as session:
            assert session.scalar(select(func.count()).select_from(orm.Node)) == b.n
            assert session.scalar(select(func.count()).select_from(orm.Edge)) == b.owner.size
            broken = session.connection().exec_driver_sql("PRAGMA foreign_key_check").all()
            assert not broken, f"rows break foreign keys: {broken[:5]}"
            rng = np.random.default_rng(3)
            for pk in rng.integers(1, b.n + 1, samples).tolist():
                node = session.get(orm.Node, pk)
                assert node is not None
                cached = orjson.loads(node.document)
                assert rows.document_from_rows(session, node) == cached, node.id
                lom = orjson.loads(rows.lom_slice(node.document, node.lom_offset))
                assert lom == cached["lom"], node.id
    finally:
        database.dispose()
