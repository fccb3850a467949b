"""The refresher: documents behind their values rendered again, in the background, a batch at
a time, and exactly the bytes a read showed meanwhile."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import anyio
import orjson
import pytest
from sqlalchemy import func, select

from sim_bridge.seed import seed
from storage import nodes, orm
from storage.config import Settings
from storage.db import Database, make_engine
from storage.files.blobs import DatabaseBlobs
from storage.nodes import rows
from storage.runtime.refresher import Refresher
from tests.conftest import fresh_database_url
from tests.factories import report_legs

pytestmark = pytest.mark.anyio


@pytest.fixture
def database(backend: str, tmp_path: Path) -> Iterator[Database]:
    with fresh_database_url(backend, tmp_path) as url:
        db = Database(make_engine(Settings(database_url=url)))
        with db.write() as session:
            seed(session, DatabaseBlobs(chunk_bytes=64 * 1024))
        yield db
        db.dispose()


def behind(database: Database) -> int:
    with database.read() as session:
        return int(
            session.scalar(
                select(func.count())
                .select_from(orm.NodeVersion)
                .where(orm.NodeVersion.rendered_revision != orm.NodeVersion.revision)
            )
            or 0
        )


def test_a_pass_renders_every_document_behind_in_batches(database):
    report_legs(database, 1.0)
    assert behind(database) > 6  # the legs, and the head their outputs reach
    with database.read() as session:
        shown = {d.id: d for d in nodes.documents(session, ["elma-leg-l1", "elma-head"])}
    refresher = Refresher(database, every_s=60, batch=2)
    assert refresher.run_once() == refresher.rendered >= 7
    assert behind(database) == 0
    with database.read() as session:
        stored = {d.id: d for d in nodes.documents(session, ["elma-leg-l1", "elma-head"])}
    assert stored == shown
    assert refresher.run_once() == 0


async def test_in_the_background_it_keeps_up_with_values(database):
    refresher = Refresher(database, every_s=0.05, batch=200)
    await refresher.start()
    try:
        for k in range(5):
            await anyio.to_thread.run_sync(report_legs, database, float(k))
        with anyio.fail_after(10):
            while behind(database):
                await anyio.sleep(0.05)
    finally:
        await refresher.aclose()
    with database.read() as session:
        row = session.execute(
            select(orm.Node.document).where(orm.Node.id == "elma-leg-l1")
        ).scalar_one()
    stored = orjson.loads(row)  # as stored, not laid over: rendered again at the last value
    alpha = [
        nv["value"]
        for block in rows.blocks_of(stored["lom"]["control"])
        for nv in block["network_variables"]
        if nv["name"] == "nvoAlphaPos"
    ]
    assert alpha == [4.0]
    assert refresher.rendered >= 7
