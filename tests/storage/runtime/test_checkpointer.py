"""The SQLite checkpoint: the write-ahead log copied into the database in the background,
in a turn of the writers, so that the log starts again instead of growing."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path

import pytest

from lom.access import SYSTEM
from sim_bridge.seed import seed
from storage import values
from storage.config import Settings
from storage.db import WAL_BACKSTOP_PAGES, Database
from storage.files.blobs import DatabaseBlobs
from storage.runtime.checkpointer import Checkpointer
from storage.types import utcnow
from tests.conftest import fresh_database_url

LEGS = [f"elma-leg-{leg}" for leg in ("l1", "l2", "l3", "r1", "r2", "r3")]


@pytest.fixture
def database(tmp_path: Path) -> Iterator[Database]:
    with fresh_database_url("sqlite", tmp_path) as url:
        db = Database.open(Settings(database_url=url, sqlite_checkpoint_s=1))
        with db.write() as session:
            seed(session, DatabaseBlobs(chunk_bytes=64 * 1024))
        yield db
        db.dispose()


def report(database: Database, k: float) -> None:
    with database.write() as session:
        values.ingest(
            session,
            [values.Value(leg, "nvoAlphaPos", k) for leg in LEGS],
            actor=SYSTEM,
            may_set=values.BOTH,
            source="sim",
            now=utcnow(),
            max_future=timedelta(seconds=60),
        )


def log_frames(database: Database) -> int:
    """Frames in the write-ahead log now (as a checkpoint tells, copying them)."""
    with database.engine.connect() as connection:
        driver = connection.connection.driver_connection
        assert driver is not None
        return int(driver.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchone()[1])


def pragma(database: Database, name: str) -> int:
    with database.engine.connect() as connection:
        driver = connection.connection.driver_connection
        assert driver is not None
        return int(driver.execute(f"PRAGMA {name}").fetchone()[0])


def test_commits_leave_the_log_to_the_checkpoint_and_keep_a_backstop(tmp_path: Path) -> None:
    with fresh_database_url("sqlite", tmp_path) as url:
        for every_s, pages in ((1.0, WAL_BACKSTOP_PAGES), (0.0, 1000)):
            database = Database.open(Settings(database_url=url, sqlite_checkpoint_s=every_s))
            assert pragma(database, "wal_autocheckpoint") == pages
            database.dispose()


def test_a_checkpoint_copies_the_log_and_the_next_writer_starts_it_again(
    database: Database,
) -> None:
    checkpointer = Checkpointer(database, 1.0)
    for k in range(20):
        report(database, float(k))
    copied = checkpointer.run_once()  # every frame of the twenty writes
    assert copied > 0
    assert (checkpointer.passes, checkpointer.pages) == (1, copied)
    assert checkpointer.run_once() == 0  # nothing new
    report(database, 100.0)  # starts the log again: it holds this write alone
    alone = log_frames(database)
    assert 0 < alone < copied / 5
    report(database, 101.0)
    again = checkpointer.run_once()  # the log started again: only this write's
    assert 0 < again <= 2 * alone
    assert checkpointer.pages == copied + again
    with database.read() as session:
        current = values.current(session, [(leg, "nvoAlphaPos") for leg in LEGS])
    assert [value for _, value in current] == [101.0] * len(LEGS)  # nothing lost


def test_a_checkpoint_waits_for_the_writer_in_its_turn(database: Database) -> None:
    checkpointer = Checkpointer(database, 1.0)
    assert database.gate is not None
    entered, release = threading.Event(), threading.Event()
    done: list[float] = []

    def writer() -> None:
        with database.write():
            entered.set()
            release.wait(10)

    def checkpoint() -> None:
        checkpointer.run_once()
        done.append(time.monotonic())

    holding = threading.Thread(target=writer)
    holding.start()
    entered.wait(10)
    waiting = threading.Thread(target=checkpoint)
    waiting.start()
    time.sleep(0.3)
    assert not done  # no copy while a writer holds its turn
    released = time.monotonic()
    release.set()
    holding.join(10)
    waiting.join(10)
    assert done
    assert done[0] >= released
