"""The migrations build exactly the schema the ORM models declare, and go down again."""

from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect

from storage import orm
from storage.migrate import alembic_config, comparing, upgrade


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
    config = alembic_config()
    with engine.begin() as connection:
        config.attributes["connection"] = connection
        command.downgrade(config, "base")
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
    config = alembic_config()
    with engine.begin() as connection:
        config.attributes["connection"] = connection
        command.downgrade(config, "0009")
    with engine.connect() as connection:
        assert connection.execute(
            select(tokens.c.scopes).where(tokens.c.id == "a" * 12)
        ).scalar() == ["write"]
    engine.dispose()


def test_the_applied_revision_read_in_a_session_is_alembics_own(tmp_path):
    from alembic.script import ScriptDirectory
    from sqlalchemy.orm import Session

    from storage.config import Settings
    from storage.db import make_engine
    from storage.migrate import applied, current

    engine = make_engine(Settings(database_url=f"sqlite:///{tmp_path / 'm.db'}"))
    config = alembic_config()
    head = ScriptDirectory.from_config(config).get_current_head()
    upgrade(engine)
    with Session(engine) as session:
        assert applied(session) == current(engine) == head
    with engine.begin() as connection:
        config.attributes["connection"] = connection
        command.downgrade(config, "-1")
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
    config = alembic_config()
    with engine.begin() as connection:
        config.attributes["connection"] = connection
        command.downgrade(config, "0011")
    old_documents, old_localisations, _ = stored()
    assert b'"uri":"/api/v1/nodes/elma-leg-l1/files/2"' in old_documents["elma-leg-l1"]
    assert old_documents["elma-leg-l1"].replace(b"/api/v1/nodes/", b"nodes/") == leg
    assert old_localisations["elma-leg-l1"]["representations"][0]["uri"].startswith("/api/v1/")
    upgrade(engine)
    assert stored() == (documents, localisations, templates)
    engine.dispose()
