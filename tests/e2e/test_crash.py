"""A server killed with SIGKILL mid-import, mid-upload and mid-simulation, then started again.

After the restart the database passes its own integrity check (SQLite's
``integrity_check`` and ``foreign_key_check``; PostgreSQL's ``amcheck`` on
every index), an import is either absent or complete, an upload resumes
from the last offset it acknowledged, and the pose log holds whole frames.
"""

from __future__ import annotations

import base64
import contextlib
import hashlib
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest
from sqlalchemy import create_engine, text

from tests.conftest import fresh_database_url
from tests.e2e.conftest import Served, seeded_database, serving

pytestmark = pytest.mark.e2e
IMPORT_NODES = 40_000
WAIT_S = 120.0
"""How long to wait for the server to be seen busy: a broken test's bound, not a timing check."""


def integrity_problems(url: str) -> list[str]:
    """What the database's own checks find wrong (nothing, after a clean recovery)."""
    engine = create_engine(url)
    try:
        with engine.connect() as conn:
            if engine.dialect.name == "sqlite":
                found = [r[0] for r in conn.exec_driver_sql("PRAGMA integrity_check")]
                keys = [str(tuple(r)) for r in conn.exec_driver_sql("PRAGMA foreign_key_check")]
                return [f for f in found if f != "ok"] + keys
            conn.execute(text("CREATE EXTENSION IF NOT EXISTS amcheck"))
            indexes = conn.execute(
                text(
                    "SELECT c.oid, c.relname FROM pg_index i"
                    " JOIN pg_class c ON c.oid = i.indexrelid"
                    " JOIN pg_am a ON a.oid = c.relam"
                    # a partitioned table's index (relkind I) is checked through its partitions'
                    " WHERE a.amname = 'btree' AND c.relkind = 'i'"
                    " AND c.relnamespace = current_schema()::regnamespace"
                )
            ).all()
            assert indexes, "no indexes found in the test's schema"
            for oid, _ in indexes:  # raises on a corrupt index
                conn.execute(text("SELECT bt_index_check(:oid, true)"), {"oid": oid})
            conn.commit()
            return []
    finally:
        engine.dispose()


def wait_until(condition: Callable[[], object], what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"never saw {what}")
        time.sleep(0.01)


def kill(server: Served) -> None:
    server.process.kill()  # SIGKILL: no shutdown, no flush, no rollback but the database's own
    server.process.wait(timeout=30)


def writing(url: str) -> bool:
    """Whether a transaction of the server is writing rows right now."""
    engine = create_engine(url)
    try:
        with engine.connect() as conn:
            if engine.dialect.name == "sqlite":
                wal = Path(str(engine.url.database) + "-wal")
                return wal.exists() and wal.stat().st_size > 1024 * 1024
            active = conn.execute(
                text(
                    "SELECT count(*) FROM pg_stat_activity WHERE state = 'active'"
                    " AND pid <> pg_backend_pid() AND query ILIKE 'INSERT%'"
                )
            ).scalar_one()
            return bool(active)
    finally:
        engine.dispose()


@pytest.fixture
def empty_url(backend, tmp_path) -> Iterator[str]:
    with fresh_database_url(backend, tmp_path) as url:
        yield url


def bundle(n: int) -> dict:
    nodes = [
        {
            "id": f"crash-{i:06d}",
            "name": f"Crash {i}",
            "lom": {"adjacency": {"edges": [{"to": f"crash-{(i + 1) % n:06d}", "difficulty": 1}]}},
        }
        for i in range(n)
    ]
    return {"nodes": nodes, "device_types": []}


def test_an_import_killed_midway_is_absent_after_restart(empty_url):
    body = bundle(IMPORT_NODES)
    answers: list[object] = []
    with serving(empty_url) as server:

        def send() -> None:
            try:
                answers.append(
                    httpx.post(
                        f"{server}/api/v1/import", json=body, headers=server.headers, timeout=300
                    )
                )
            except httpx.TransportError as exc:
                answers.append(exc)

        sender = threading.Thread(target=send)
        sender.start()
        wait_until(lambda: writing(empty_url) or answers, "the import writing")
        kill(server)
        sender.join()
    assert isinstance(answers[0], httpx.TransportError), "the import finished before the kill"
    assert integrity_problems(empty_url) == []
    with serving(empty_url) as again, httpx.Client(base_url=f"{again}/api/v1") as c:
        assert c.get("/nodes", params={"limit": 1}).json()["items"] == []
        assert c.get("/routes/graph").json()["nodes"] == 0
        # and it can be imported whole now
        done = c.post("/import", json=body, headers=again.headers, timeout=300)
        assert done.status_code == 200, done.text
        assert c.get(f"/nodes/crash-{IMPORT_NODES - 1:06d}").status_code == 200


def test_an_upload_killed_mid_chunk_resumes_from_its_last_offset(backend, tmp_path):
    chunk = 64 * 1024
    data = bytes(range(256)) * (3 * chunk // 256)
    name = base64.b64encode(b"crash.bin").decode()
    with seeded_database(backend, tmp_path) as url:
        with serving(url) as server:
            tus = {**server.headers, "Tus-Resumable": "1.0.0"}
            made = httpx.post(
                f"{server}/api/v1/nodes/lab-store/uploads",
                headers={
                    **tus,
                    "Upload-Length": str(len(data)),
                    "Upload-Metadata": f"filename {name}",
                },
            )
            assert made.status_code == 201, made.text
            path, index = made.headers["location"], made.headers["lom-file-index"]
            octets = {**tus, "content-type": "application/offset+octet-stream"}
            first = httpx.patch(
                f"{server}{path}", content=data[:chunk], headers={**octets, "Upload-Offset": "0"}
            )
            assert first.status_code == 204
            half_sent, release = threading.Event(), threading.Event()

            def stalled() -> Iterator[bytes]:
                yield data[chunk : chunk + chunk // 2]
                half_sent.set()
                release.wait(WAIT_S)
                yield data[chunk + chunk // 2 : 2 * chunk]

            def send() -> None:
                with contextlib.suppress(httpx.TransportError):  # the server dies under it
                    httpx.patch(
                        f"{server}{path}",
                        content=stalled(),
                        headers={**octets, "Upload-Offset": str(chunk)},
                        timeout=WAIT_S,
                    )

            sender = threading.Thread(target=send)
            sender.start()
            assert half_sent.wait(WAIT_S)
            time.sleep(0.2)  # let the half arrive at the server before it dies
            kill(server)
            release.set()
            sender.join()
        assert integrity_problems(url) == []
        with serving(url) as again:
            # the client that made the upload resumes it, with its token: it is that token's
            tus = {**server.headers, "Tus-Resumable": "1.0.0"}
            octets = {**tus, "content-type": "application/offset+octet-stream"}
            offset = int(httpx.head(f"{again}{path}", headers=tus).headers["upload-offset"])
            assert offset == chunk  # the half chunk was never acknowledged: it is not kept
            rest = httpx.patch(
                f"{again}{path}",
                content=data[offset:],
                headers={**octets, "Upload-Offset": str(offset)},
            )
            assert rest.status_code == 204, rest.text
            stored = httpx.get(f"{again}/api/v1/nodes/lab-store/files/{index}").content
            assert hashlib.sha256(stored).digest() == hashlib.sha256(data).digest()


def test_a_simulation_killed_while_it_persists_leaves_whole_frames(backend, tmp_path):
    with seeded_database(backend, tmp_path) as url:
        engine = create_engine(url)

        def frames() -> int:
            with engine.connect() as conn:
                return int(
                    conn.execute(text("SELECT count(DISTINCT t) FROM pose_samples")).scalar_one()
                )

        try:
            with (
                serving(url) as server,
                httpx.Client(base_url=f"{server}/api/v1", headers=server.headers, timeout=60) as c,
            ):
                run = c.post("/sims", json={"robot": "elma"}).json()
                assert c.post(f"/sims/{run['id']}/start", json={"speed": "max"}).status_code == 200
                wait_until(lambda: frames() > 50, "poses persisted")
                kill(server)
            assert integrity_problems(url) == []
            with engine.connect() as conn:
                sizes = (
                    conn.execute(text("SELECT count(*) FROM pose_samples GROUP BY t"))
                    .scalars()
                    .all()
                )
                legs = conn.execute(
                    text("SELECT count(DISTINCT node_id) FROM pose_samples")
                ).scalar_one()
            assert set(sizes) == {legs}  # every frame has every leg: none half written
            with serving(url) as again, httpx.Client(base_url=f"{again}/api/v1", timeout=60) as c:
                walk = c.get("/robots/elma/animation.glb")
                assert walk.status_code == 200, walk.text
                assert walk.content[:4] == b"glTF"
                assert c.get("/nodes/elma-leg-l1/nv/nvoAlphaPos").status_code == 200
        finally:
            engine.dispose()
