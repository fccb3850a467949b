"""The document readers answer alike: the session's, SQLite's on the loop, PostgreSQL's pool."""

from __future__ import annotations

from typing import Any

import pytest

from lom.access import SYSTEM
from lom.errors import NotFound
from lom.node import NodeCreate
from storage import nodes, orm
from storage.db import Database
from storage.runtime.loop.documents import (
    PostgresDocumentReader,
    SessionDocumentReader,
    SqliteDocumentReader,
)
from storage.runtime.loop.sqlite_loop import sqlite_path
from tests.factories import node

pytestmark = pytest.mark.anyio


@pytest.fixture
def stored(engine: Any) -> Any:
    """A committed node (the readers under test read on connections of their own)."""
    database = Database(engine)
    with database.write() as s:
        nodes.create_node(s, NodeCreate.model_validate(node("reader-1")), actor=SYSTEM)
    yield database
    with database.write() as s:
        s.execute(orm.Node.__table__.delete().where(orm.Node.id == "reader-1"))
        s.execute(
            orm.AdjacencyChange.__table__.delete().where(orm.AdjacencyChange.node_id == "reader-1")
        )
        s.execute(orm.Event.__table__.delete())


async def test_every_reader_gives_the_session_s_answer(stored):
    expected = await SessionDocumentReader(stored).get("reader-1")
    path = sqlite_path(stored)
    reader = (
        PostgresDocumentReader(stored, 2)
        if stored.postgres
        else SessionDocumentReader(stored)
        if path is None
        else SqliteDocumentReader(path)
    )
    try:
        found = await reader.get("reader-1")
        assert found == expected  # the same Document, field for field
        assert found.id == "reader-1"
        with pytest.raises(NotFound):
            await reader.get("no-such-node")
    finally:
        await reader.aclose()
