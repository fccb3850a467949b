"""The fast-path tests again, over a SQLite file, with the event loop's connections.

The fast app gets the SQLite readers and acknowledgement writer that
``create_app``'s lifespan picks for a SQLite file; the plain one the classes
that go through SQLAlchemy.  The data is committed, so both see it.
"""

import asyncio
from collections.abc import AsyncIterator, Callable, Iterator
from typing import Any

import pytest

from api import services
from api.main import create_app
from lom.access import Scope
from storage import orm
from storage.config import Settings
from storage.db import Database
from storage.files.blobs import DatabaseBlobs
from storage.runtime.loop import robots
from storage.runtime.loop.acks import SqliteAcks
from storage.runtime.loop.documents import SqliteDocumentReader
from storage.runtime.loop.file_reads import SqliteFileReads
from tests.api.test_fast_paths import (  # noqa: F401  (collected here with these fixtures)
    test_a_scene_whose_mesh_is_a_generated_or_missing_file,
    test_a_token_without_read_is_refused_on_the_fast_paths_too,
    test_acknowledgements_move_the_window,
    test_acknowledgements_that_change_nothing,
    test_documents,
    test_downloads,
    test_files_a_browser_would_render_are_attachments,
    test_scenes,
    test_slices,
    test_slices_and_acks_answer_only_the_sessions_opener,
)
from tests.conftest import api_client, fresh_database_url, make_token, settings_for_tests

pytestmark = pytest.mark.anyio


@pytest.fixture
def file_database(tmp_path) -> Iterator[tuple[Database, str]]:
    with fresh_database_url("sqlite", tmp_path) as url:
        database = Database.open(Settings(database_url=url))
        yield database, url
        database.dispose()


@pytest.fixture
async def apps(file_database) -> AsyncIterator[tuple[Any, Any]]:
    """The fast app with the event loop's SQLite classes, started as a server starts it; the
    plain one with SQLAlchemy's, inline."""
    database, url = file_database
    settings = settings_for_tests(url)
    blobs = DatabaseBlobs(64)
    fast = services.build(settings, database, blobs=blobs)
    plain = services.build(settings, database, wiring=services.Wiring.INLINE, blobs=blobs)
    assert isinstance(fast.documents, SqliteDocumentReader)
    assert isinstance(fast.file_reads, SqliteFileReads)
    assert isinstance(fast.acks, SqliteAcks)
    assert isinstance(fast.site_store, robots.SqliteSiteStore)
    await fast.start()
    yield create_app(services=fast), create_app(services=plain, fast_paths=False)
    await fast.aclose()
    plain.close()


@pytest.fixture
async def clients(apps, file_database) -> AsyncIterator[Any]:
    token = make_token(file_database[0], "test admin", [Scope.admin])
    fast, slow = (api_client(app, token) for app in apps)
    async with fast, slow:
        yield fast, slow


@pytest.fixture
def mint(file_database) -> Callable[[str, list[Scope]], str]:
    """Makes a token in the SQLite file both apps read."""
    return lambda name, scopes: make_token(file_database[0], name, scopes)


@pytest.fixture
def elma(file_database) -> None:
    from sim_bridge.seed import seed

    database, _ = file_database
    with database.write() as s:
        seed(s, DatabaseBlobs(64))


@pytest.fixture
def snapshot(file_database) -> Any:
    database, _ = file_database

    def take() -> dict[str, list[tuple[Any, ...]]]:
        with database.read() as s:
            return {
                table.name: sorted((tuple(r) for r in s.execute(table.select())), key=repr)
                for table in orm.Base.metadata.sorted_tables
            }

    return take


async def test_a_cold_scene_is_packed_off_the_event_loop(clients, elma, monkeypatch):
    """Packing meshes takes tens of ms; on the loop every other request would wait for it."""
    from sim_bridge import posing

    fast, slow = clients
    posing._templates.clear()
    posing._meshes.clear()
    loaded_on_loop: list[bool] = []
    load = posing._mesh

    def spy(*args: Any) -> Any:
        try:
            asyncio.get_running_loop()
        except RuntimeError:
            loaded_on_loop.append(False)
        else:
            loaded_on_loop.append(True)
        return load(*args)

    monkeypatch.setattr(posing, "_mesh", spy)
    cold = await fast.get("/robots/elma/scene.glb")
    warm = await fast.get("/robots/elma/scene.glb")

    assert cold.status_code == warm.status_code == 200
    assert cold.content == warm.content == (await slow.get("/robots/elma/scene.glb")).content
    assert loaded_on_loop
    assert not any(loaded_on_loop)
