"""The migrations build exactly the schema the ORM models declare, and go down again,
keeping what each schema holds."""

import itertools

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine, func, inspect, select

from storage import orm
from storage.migrate import alembic_config, comparing, downgrade, upgrade

SCRIPT = ScriptDirectory.from_config(alembic_config())


def test_migrated_schema_matches_the_models(engine):
    with engine.connect() as connection:
        include = comparing(connection.dialect.name)
        context = MigrationContext.configure(
            connection, opts={"compare_type": True, "include_object": include}
        )
        assert compare_metadata(context, orm.Base.metadata) == []


def test_every_migration_goes_down_and_up_again(tmp_path):
    from storage.config import Settings
    from storage.db import make_engine

    engine = make_engine(Settings(database_url=f"sqlite:///{tmp_path / 'm.db'}"))
    upgrade(engine)
    downgrade(engine, "base")
    assert inspect(engine).get_table_names() == ["alembic_version"]
    upgrade(engine)
    assert "uploads" in inspect(engine).get_table_names()
    engine.dispose()


def test_unlimited_writers_keep_writing_the_registry_after_0010(tmp_path):
    from sqlalchemy import insert, select

    from storage.config import Settings
    from storage.db import make_engine
    from storage.types import utcnow

    engine = make_engine(Settings(database_url=f"sqlite:///{tmp_path / 'm.db'}"))
    upgrade(engine, "0009")
    tokens = orm.ApiToken.__table__
    made = {"name": "t", "secret_sha256": "0" * 64, "created_at": utcnow()}
    with engine.begin() as connection:
        connection.execute(
            insert(tokens),
            [
                {**made, "id": "a" * 12, "scopes": ["write"], "node_prefixes": [], "sites": []},
                {**made, "id": "b" * 12, "scopes": ["write"], "node_prefixes": ["x."], "sites": []},
                {**made, "id": "c" * 12, "scopes": ["read"], "node_prefixes": [], "sites": []},
            ],
        )
    upgrade(engine)
    with engine.connect() as connection:
        scopes = dict(connection.execute(select(tokens.c.id, tokens.c.scopes)).all())
    assert scopes == {"a" * 12: ["registry", "write"], "b" * 12: ["write"], "c" * 12: ["read"]}
    downgrade(engine, "0009")
    with engine.connect() as connection:
        assert connection.execute(
            select(tokens.c.scopes).where(tokens.c.id == "a" * 12)
        ).scalar() == ["write"]
    engine.dispose()


def test_the_applied_revision_read_in_a_session_is_alembics_own(tmp_path):
    from sqlalchemy.orm import Session

    from storage.config import Settings
    from storage.db import make_engine
    from storage.migrate import applied, current

    engine = make_engine(Settings(database_url=f"sqlite:///{tmp_path / 'm.db'}"))
    head = SCRIPT.get_current_head()
    upgrade(engine)
    with Session(engine) as session:
        assert applied(session) == current(engine) == head
    downgrade(engine, "-1")
    with Session(engine) as session:
        assert applied(session) == current(engine) != head


def test_0012_takes_the_api_prefix_out_of_the_stored_mesh_uris(tmp_path):
    from sqlalchemy import select

    from sim_bridge.seed import seed
    from storage.config import Settings
    from storage.db import Database, make_engine
    from storage.files.blobs import DatabaseBlobs

    engine = make_engine(Settings(database_url=f"sqlite:///{tmp_path / 'm.db'}"))
    upgrade(engine)
    database = Database(engine)
    with database.write() as session:
        seed(session, DatabaseBlobs(64 * 1024))

    def stored() -> tuple[dict[str, bytes], dict[str, object], dict[str, object]]:
        with engine.connect() as connection:
            rows = connection.execute(
                select(orm.Node.id, orm.Node.document, orm.Node.localisation)
            ).all()
            templates = dict(
                connection.execute(select(orm.DeviceType.name, orm.DeviceType.template)).all()
            )
        return {i: d for i, d, _ in rows}, {i: loc for i, _, loc in rows}, templates

    documents, localisations, templates = stored()
    leg = documents["elma-leg-l1"]
    assert b'"uri":"nodes/elma-leg-l1/files/2"' in leg
    downgrade(engine, "0011")
    old_documents, old_localisations, _ = stored()
    assert b'"uri":"/api/v1/nodes/elma-leg-l1/files/2"' in old_documents["elma-leg-l1"]
    assert old_documents["elma-leg-l1"].replace(b"/api/v1/nodes/", b"nodes/") == leg
    assert old_localisations["elma-leg-l1"]["representations"][0]["uri"].startswith("/api/v1/")
    upgrade(engine)
    assert stored() == (documents, localisations, templates)
    engine.dispose()


def test_a_database_keeps_every_row_down_through_each_migration_and_up_again(backend, tmp_path):
    """SQLite alters a table by copying it and dropping the original: with the foreign keys
    enforced, that drop deleted every row referring to the table (0013's upgrade emptied
    the edges, variables and files of every database that held nodes)."""
    from sim_bridge.seed import seed
    from storage.config import Settings
    from storage.db import Database, make_engine
    from storage.files.blobs import DatabaseBlobs
    from tests.conftest import fresh_database_url

    with fresh_database_url(backend, tmp_path) as url:
        engine = make_engine(Settings(database_url=url))
        try:
            with Database(engine).write() as session:
                seed(session, DatabaseBlobs(64 * 1024))
            walk_down_and_up(engine)
        finally:
            engine.dispose()


def walk_down_and_up(engine: Engine) -> None:
    """Take ``engine``'s database down one migration at a time to the first and up again,
    checking at each step that every table still there holds as many rows as before."""
    steps = list(itertools.pairwise(s.revision for s in SCRIPT.walk_revisions()))  # newest first
    seen = {steps[0][0]: table_rows(engine)}
    assert seen[steps[0][0]]["edges"] > 0
    assert seen[steps[0][0]]["network_variables"] > 0
    for above, below in steps:
        downgrade(engine, below)
        seen[below] = table_rows(engine)
        assert kept(seen[above], seen[below]), f"rows lost going down to {below}"
    last = seen[steps[-1][1]]
    for above, _ in reversed(steps):
        upgrade(engine, above)
        now = table_rows(engine)
        assert kept(last, now), f"rows lost going up to {above}"
        assert set(now) == set(seen[above])
        last = now


def table_rows(engine: Engine) -> dict[str, int]:
    """The rows of each table of the ORM's that the database holds now."""
    present = set(inspect(engine).get_table_names())
    with engine.connect() as connection:
        return {
            table.name: connection.scalar(select(func.count()).select_from(table)) or 0
            for table in orm.Base.metadata.sorted_tables
            if table.name in present
        }


def kept(before: dict[str, int], after: dict[str, int]) -> bool:
    """Whether every table of ``before`` that is still there holds as many rows."""
    return all(after[table] == n for table, n in before.items() if table in after)


def test_migrations_that_would_leave_a_key_broken_change_nothing(tmp_path):
    """The keys SQLite does not enforce while migrations run are checked before the commit."""
    import sqlite3

    import pytest

    from storage.config import Settings
    from storage.db import make_engine
    from storage.migrate import current

    path = tmp_path / "m.db"
    engine = make_engine(Settings(database_url=f"sqlite:///{path}"))
    try:
        upgrade(engine, "0012")
        with sqlite3.connect(path) as other:  # keys not enforced: an edge from no node
            other.execute(
                "INSERT INTO edges (src_pk, position, dst_id, difficulty, kind, step_free,"
                " direction) VALUES (999, 0, 'nowhere', 1.0, 'corridor', 1, 'both')"
            )
        with pytest.raises(RuntimeError, match="2 foreign keys would be broken"):
            upgrade(engine)
        assert current(engine) == "0012"
        assert "series" not in inspect(engine).get_table_names()
    finally:
        engine.dispose()


def test_0014_moves_each_nodes_versions_apart_and_back_keeping_every_etag(backend, tmp_path):
    """A document behind its values stays behind, at the same revision, both ways: every
    read answers the same body under the same ETag after the move and after the move
    back."""
    from datetime import timedelta

    import sqlalchemy as sa

    from lom.access import SYSTEM
    from sim_bridge.seed import seed
    from storage import nodes, values
    from storage.config import Settings
    from storage.db import Database, make_engine
    from storage.files.blobs import DatabaseBlobs
    from storage.types import utcnow
    from tests.conftest import fresh_database_url

    with fresh_database_url(backend, tmp_path) as url:
        engine = make_engine(Settings(database_url=url))
        database = Database(engine)
        try:
            with database.write() as session:
                seed(session, DatabaseBlobs(64 * 1024))
            with database.write() as session:
                values.ingest(
                    session,
                    [values.Value("elma-leg-l1", "nvoAlphaPos", 12.0)],
                    actor=SYSTEM,
                    may_set=values.BOTH,
                    source="rest",
                    now=utcnow(),
                    max_future=timedelta(seconds=1),
                )

            def read() -> dict[str, tuple[bytes, str]]:
                with database.read() as session:
                    ids = session.scalars(select(orm.Node.id)).all()
                    return {d.id: (d.body, d.etag) for d in nodes.documents(session, ids)}

            documents = read()
            with engine.connect() as connection:
                versions = dict(
                    (i, (r, shown))
                    for i, r, shown in connection.execute(
                        select(
                            orm.Node.id,
                            orm.NodeVersion.revision,
                            orm.NodeVersion.rendered_revision,
                        ).select_from(orm.VERSIONED)
                    )
                )
            downgrade(engine, "0013")
            old = sa.table(
                "nodes",
                sa.column("id"),
                sa.column("revision"),
                sa.column("rendered_revision"),
            )
            with engine.connect() as connection:
                found = {
                    i: (r, shown)
                    for i, r, shown in connection.execute(
                        select(old.c.id, old.c.revision, old.c.rendered_revision)
                    )
                }
            assert found == versions
            assert found["elma-leg-l1"][1] == found["elma-leg-l1"][0] - 1  # still behind
            upgrade(engine)
            assert read() == documents
        finally:
            engine.dispose()
