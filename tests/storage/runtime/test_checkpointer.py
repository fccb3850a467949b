"""The SQLite checkpoint: the write-ahead log copied into the database in the background,
in a turn of the writers, so that the log starts again instead of growing."""

from __future__ import annotations

import logging
import sqlite3
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import anyio
import pytest

from sim_bridge.seed import seed
from storage import values
from storage.config import Settings
from storage.db import WAL_BACKSTOP_PAGES, Database
from storage.files.blobs import DatabaseBlobs
from storage.runtime.checkpointer import Checkpointer
from tests.conftest import fresh_database_url
from tests.factories import ELMA_LEGS, report_legs


@pytest.fixture
def database(tmp_path: Path) -> Iterator[Database]:
    with fresh_database_url("sqlite", tmp_path) as url:
        db = Database.open(Settings(database_url=url, sqlite_checkpoint_s=1))
        with db.write() as session:
            seed(session, DatabaseBlobs(chunk_bytes=64 * 1024))
        yield db
        db.dispose()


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
        report_legs(database, float(k))
    copied = checkpointer.run_once()  # every frame of the twenty writes
    assert copied > 0
    assert (checkpointer.passes, checkpointer.pages) == (1, copied)
    assert checkpointer.run_once() == 0  # nothing new
    report_legs(database, 100.0)  # starts the log again: it holds this write alone
    alone = log_frames(database)
    assert 0 < alone < copied / 5
    report_legs(database, 101.0)
    again = checkpointer.run_once()  # the log started again: only this write's
    assert 0 < again <= 2 * alone
    assert checkpointer.pages == copied + again
    with database.read() as session:
        current = values.current(session, [(leg, "nvoAlphaPos") for leg in ELMA_LEGS])
    assert [value for _, value in current] == [101.0] * len(ELMA_LEGS)  # nothing lost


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


@pytest.mark.anyio
async def test_a_pass_that_finds_the_database_held_alone_is_logged_and_tried_again(
    database: Database, caplog: pytest.LogCaptureFixture
) -> None:
    database.engine.dispose()  # the pool's connections would keep the other process out
    other = sqlite3.connect(str(database.engine.url.database), isolation_level=None, timeout=0)
    other.execute("PRAGMA locking_mode=EXCLUSIVE")  # kept until it closes, past its commit
    other.execute("BEGIN EXCLUSIVE")
    other.execute("COMMIT")
    checkpointer = Checkpointer(database, 0.05)
    caplog.set_level(logging.WARNING, logger="storage.runtime.periodic")
    await checkpointer.start()
    try:
        with anyio.fail_after(10):
            while "the SQLite checkpoint could not run" not in caplog.text:
                await anyio.sleep(0.05)
        assert checkpointer.passes == 0
        other.close()
        with anyio.fail_after(10):
            while checkpointer.passes == 0:  # the passes go on
                await anyio.sleep(0.05)
        await anyio.to_thread.run_sync(report_legs, database, 2.0)
        with anyio.fail_after(10):
            while checkpointer.pages == 0:  # and copy what is written
                await anyio.sleep(0.05)
    finally:
        other.close()
        await checkpointer.aclose()
