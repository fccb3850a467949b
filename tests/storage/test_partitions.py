"""Points by the day on PostgreSQL: partitions made ahead, points in their day's, days dropped
whole; on SQLite, nothing to do."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest
from sqlalchemy import BigInteger, Column, MetaData, Table, func, select

from lom.access import SYSTEM
from sim_bridge.seed import seed
from storage import orm, partitions, values
from storage.config import Settings
from storage.db import Database, make_engine
from storage.files.blobs import DatabaseBlobs
from tests.conftest import fresh_database_url

TODAY = datetime(2026, 6, 10, tzinfo=UTC).date()


@pytest.fixture
def database(backend: str, tmp_path: Path) -> Iterator[Database]:
    """A committed database of its own: partitions are made by DDL, which a test's
    transaction would not hold back."""
    with fresh_database_url(backend, tmp_path) as url:
        db = Database(make_engine(Settings(database_url=url)))
        with db.write() as session:
            seed(session, DatabaseBlobs(64 * 1024))
        yield db
        db.dispose()


def report(database: Database, *days_ago: float) -> None:
    noon = datetime.combine(TODAY, datetime.min.time(), tzinfo=UTC) + timedelta(hours=12)
    with database.write() as session:
        done = values.ingest(
            session,
            [
                values.Value("elma-leg-l1", "nvoAlphaPos", float(k), noon - timedelta(days=d))
                for k, d in enumerate(days_ago)
            ],
            actor=SYSTEM,
            may_set=values.BOTH,
            source="sim",
            now=noon,
            max_future=timedelta(0),
            deliver=False,
        )
    assert not done.refused


def rows_in(database: Database, name: str) -> int:
    table = Table(name, MetaData(), Column("t_us", BigInteger))
    with database.read() as session:
        return int(session.scalar(select(func.count()).select_from(table)) or 0)


def points(database: Database) -> int:
    with database.read() as session:
        return int(session.scalar(select(func.count()).select_from(orm.SeriesPoint)) or 0)


def test_days_get_their_partitions_ahead_and_go_whole(database, backend):
    with database.write() as session:
        made = partitions.ensure(session, TODAY - timedelta(days=10))
    if backend == "sqlite":
        assert made == 0
        report(database, 9, 1)
        with database.write() as session:
            assert partitions.drop_before(session, TODAY) == 0
        assert points(database) == 2
        return
    assert made == partitions.AHEAD_DAYS + 1
    with database.read() as session:
        assert len(partitions.days(session)) == made
    report(database, 9, 8, 5, 1)  # three in their days' partitions, one (1 day ago) in none
    nine = partitions.partition_name(TODAY - timedelta(days=9))
    assert rows_in(database, nine) == 1
    assert rows_in(database, partitions.DEFAULT) == 1

    with database.write() as session:
        assert partitions.drop_before(session, TODAY - timedelta(days=6)) == 4  # -10 .. -7
    assert points(database) == 2  # 5 and 1 days ago: the days before -6 went whole
    with database.write() as session:  # made again, less the day the default one holds
        assert partitions.ensure(session, TODAY - timedelta(days=1)) == 7  # 0 .. +6 (-1 held)
        assert partitions.ensure(session, TODAY - timedelta(days=1)) == 0
