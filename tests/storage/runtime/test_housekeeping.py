"""Housekeeping: old rows pruned in batches by the lease holder, unreferenced blobs collected
after their grace, and never a blob a writer is publishing."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import func, insert, select, update

from lom.access import SYSTEM
from lom.file_transfer import FileRequest, SessionOpen
from lom.node import NodeCreate
from storage import events, files, nodes, orm, values
from storage.config import Settings
from storage.db import Database, make_engine
from storage.files import transfers
from storage.files.blobs import BlobStore, DatabaseBlobs, FilesystemBlobs
from storage.nodes import adjacency
from storage.runtime import housekeeping
from storage.runtime.housekeeping import Housekeeper
from storage.types import utcnow
from tests.conftest import fresh_database_url

LATER = timedelta(days=30)
"""Where a pass is run from: past every retention and grace."""


@pytest.fixture
def database(backend: str, tmp_path: Path) -> Iterator[Database]:
    with fresh_database_url(backend, tmp_path) as url:
        db = Database(make_engine(Settings(database_url=url)))
        yield db
        db.dispose()


@pytest.fixture
def keeper() -> Iterator[Any]:
    """Housekeepers, their lease connections closed after the test."""
    made: list[Housekeeper] = []

    def make(database: Database, blobs: BlobStore, **settings: Any) -> Housekeeper:
        url = database.engine.url.render_as_string(hide_password=False)
        made.append(Housekeeper(database, blobs, Settings(database_url=url, **settings)))
        return made[-1]

    yield make
    for one in made:
        one.leases.close()


def count(database: Database, column: Any) -> int:
    with database.read() as s:
        return int(s.scalar(select(func.count(column))) or 0)


def test_old_rows_go_in_batches_and_new_ones_stay(database, keeper):
    with database.write() as s:
        for n in range(25):
            events.emit(s, f"node/{n}", "lom", {"n": n})
        s.execute(
            insert(orm.AgentJob),
            [
                {
                    "id": f"job{n}",
                    "task": {},
                    "status": "running" if n < 3 else "done",
                    "budget": 1,
                    "visits": 0,
                    "trace": [],
                    "created_at": utcnow(),
                    "updated_at": utcnow(),
                }
                for n in range(8)
            ],
        )
    with database.write() as s:
        events.emit(s, "node/new", "lom", {})
    new = utcnow() + LATER  # written "now" from the pass's point of view
    with database.write() as s:
        s.execute(update(orm.Event).where(orm.Event.topic == "node/new").values(at=new))
    before = housekeeping.counters()

    done = keeper(database, DatabaseBlobs(64), housekeeping_batch=10).run_once(utcnow() + LATER)

    assert done is not None
    assert (done["events"], done["agent_jobs"]) == (25, 5)
    with database.read() as s:
        assert list(s.scalars(select(orm.Event.topic))) == ["node/new"]
        assert set(s.scalars(select(orm.AgentJob.status))) == {"running"}
    after = housekeeping.counters()
    assert after["events"] - before.get("events", 0) == 25
    assert after["passes"] == before.get("passes", 0) + 1


def test_rate_buckets_idle_for_a_day_go_and_busy_ones_stay(database, keeper):
    now = utcnow()
    with database.write() as s:
        s.execute(
            insert(orm.RateBucket),
            [
                {"key": "idle", "level": -5.0, "granted": 1.0, "at": (now - 2 * LATER).timestamp()},
                {"key": "busy", "level": 3.0, "granted": 1.0, "at": (now + LATER).timestamp()},
            ],
        )
    done = keeper(database, DatabaseBlobs(64)).run_once(now + LATER)
    assert done is not None
    assert done["rate_buckets"] == 1
    with database.read() as s:
        assert list(s.scalars(select(orm.RateBucket.key))) == ["busy"]


def test_series_keep_their_points_and_windows_as_long_as_the_settings_say(database, keeper):
    """Raw points past series_retention_s go, series by series, in batches; their rollup
    windows stay until series_rollup_retention_s; nothing younger goes."""
    from sim_bridge.seed import seed

    with database.write() as s:
        seed(s, DatabaseBlobs(64 * 1024))
    now = utcnow()
    day = timedelta(days=1)
    times = [now - 40 * day + k * timedelta(seconds=30) for k in range(20)]  # old: 10 min
    times += [now - day + k * timedelta(seconds=30) for k in range(4)]  # young
    with database.write() as s:
        for node in ("elma-leg-l1", "elma-leg-l2"):
            values.ingest(
                s,
                [values.Value(node, "nvoAlphaPos", float(k), t) for k, t in enumerate(times)],
                actor=SYSTEM,
                may_set=values.BOTH,
                source="sim",
                now=now,
                max_future=timedelta(0),
                deliver=False,
            )

    def kept() -> tuple[int, dict[int, int]]:
        with database.read() as s:
            points = int(s.scalar(select(func.count()).select_from(orm.SeriesPoint)) or 0)
            widths = dict(
                s.execute(
                    select(orm.SeriesRollup.width_us, func.count()).group_by(
                        orm.SeriesRollup.width_us
                    )
                ).all()
            )
        return points, widths

    points, widths = kept()
    assert points == 48
    first = keeper(
        database,
        DatabaseBlobs(64),
        housekeeping_batch=10,
        series_retention_s=30 * 86400,
        series_rollup_retention_s=60 * 86400,
    )
    done = first.run_once(now)
    first.leases.close()  # the lease goes to the next housekeeper
    assert done is not None
    assert done["series_points"] == 40
    after, after_widths = kept()
    assert after == 8
    assert after_widths == widths  # the windows are kept longer
    again = keeper(database, DatabaseBlobs(64), series_rollup_retention_s=7 * 86400).run_once(now)
    assert again is not None
    young = [values.micros(t) for t in times[20:]]
    assert kept()[1] == {  # the young points' windows, of each of the two series
        width: 2 * len({t // width for t in young}) for width in (60_000_000, 3_600_000_000)
    }
    assert kept()[0] == 8


def test_rollups_catch_up_and_points_not_yet_in_them_outlive_their_retention(database, keeper):
    """A server whose rollups fell behind (the mark 41 days back) keeps the raw points after
    the mark, however old, until the catch-up has added them to their windows."""
    from sim_bridge.seed import seed

    with database.write() as s:
        seed(s, DatabaseBlobs(64 * 1024))
    now = utcnow()
    old = [now - timedelta(days=40) + k * timedelta(seconds=30) for k in range(20)]
    with database.write() as s:
        s.execute(update(orm.RollupMark).values(t_us=values.micros(now - timedelta(days=41))))
        values.ingest(
            s,
            [values.Value("elma-leg-l1", "nvoAlphaPos", float(k), t) for k, t in enumerate(old)],
            actor=SYSTEM,
            may_set=values.BOTH,
            source="sim",
            now=now,
            max_future=timedelta(0),
            deliver=False,
        )
    first = keeper(database, DatabaseBlobs(64), series_retention_s=30 * 86400)
    done = first.run_once(now)
    assert done is not None
    assert done["series_points"] == 0  # in no window yet: kept
    assert count(database, orm.SeriesRollup.t_us) == 0
    windows = sum(len({values.micros(t) // w for t in old}) for w in (60_000_000, 3_600_000_000))
    written = first.roll_up(now)
    assert written is not None
    assert written >= windows  # and those of the seed's own values, after the mark too
    with database.read() as s:
        old_windows = s.scalar(
            select(func.count()).where(
                orm.SeriesRollup.t_us < values.micros(now - timedelta(days=1))
            )
        )
        assert old_windows == windows  # ten minutes' 1 min windows, and their hours'
        assert s.scalar(select(orm.RollupMark.t_us)) == values.micros(now - timedelta(seconds=10))
    done = first.run_once(now)
    assert done is not None
    assert done["series_points"] == 20
    assert housekeeping.counters()["series_rollup_windows"] >= written


def test_nothing_young_is_pruned(database, keeper):
    with database.write() as s:
        events.emit(s, "node/a", "lom", {})
    done = keeper(database, DatabaseBlobs(64)).run_once()
    assert done is not None
    assert not any(done.values())
    assert count(database, orm.Event.seq) == 1


def test_a_graph_older_than_the_pruned_changes_reloads_whole(database, keeper):
    with database.write() as s:
        for name in ("a", "b", "c"):
            adjacency.bump(s, [name])
    with database.write() as s:
        s.execute(update(orm.AdjacencyChange).values(at=utcnow() - LATER))
        adjacency.bump(s, ["d"])  # revision 4, new
    with database.read() as s:
        assert adjacency.changes_since(s, 1) == (4, {"b", "c", "d"})

    keeper(database, DatabaseBlobs(64)).run_once(utcnow() + timedelta(days=1, hours=1) - LATER)

    with database.read() as s:
        kept = sorted(s.scalars(select(orm.AdjacencyChange.revision)))
        assert kept == [3, 3, 4]  # c's change, the whole-graph mark, d's change
        assert adjacency.changes_since(s, 0) == (4, adjacency.WHOLE_GRAPH)
        assert adjacency.changes_since(s, 2) == (4, adjacency.WHOLE_GRAPH)
        assert adjacency.changes_since(s, 3) == (4, {"d"})
        assert adjacency.changes_since(s, 4) == (4, set())


def test_expired_transfer_sessions_and_uploads_go_and_free_their_blobs(database, keeper):
    blobs = DatabaseBlobs(64)
    with database.write() as s:
        nodes.create_node(s, NodeCreate(id="a", name="A"), actor=SYSTEM)
        opened = SessionOpen(request=FileRequest.OPEN_TO_SEND)
        transfers.open_session(s, blobs, "a", 0, opened, utcnow(), caller=SYSTEM)
        s.add(
            orm.Upload(
                id="u" * 32, node_pk=nodes.pk_of(s, "a"), file_index=3, name="u.bin",
                media_type="x/y", metadata_header="", length=10, offset=4, chunks=1,
                created_at=utcnow(), expires_at=utcnow(), completed_at=None, token_id=None,
            )
        )  # fmt: skip
        s.flush()
        s.add(orm.UploadChunk(upload_id="u" * 32, seq=0, data=b"half"))
    hk = keeper(database, blobs)
    soon = hk.run_once(utcnow() + timedelta(hours=2))  # expired, not yet a day past
    assert soon is not None
    assert (soon["transfer_sessions"], soon["uploads"], soon["blobs"]) == (0, 0, 0)

    done = hk.run_once(utcnow() + LATER)

    assert done is not None
    assert (done["transfer_sessions"], done["uploads"], done["blobs"]) == (1, 1, 1)
    assert count(database, orm.TransferSession.id) == 0
    assert count(database, orm.UploadChunk.seq) == 0  # with their upload


def put_file(database: Database, blobs: BlobStore, node_id: str, data: bytes) -> str:
    with database.write() as s:
        if s.scalar(select(orm.Node.pk).where(orm.Node.id == node_id)) is None:
            nodes.create_node(s, NodeCreate(id=node_id, name="N"), actor=SYSTEM)
        return files.put(s, blobs, node_id, 2, name="f.bin", media_type="x/y", data=data).sha256


def blob_kinds(tmp_path: Path) -> list[BlobStore]:
    return [DatabaseBlobs(4), FilesystemBlobs(tmp_path / "blobs", 4)]


@pytest.mark.parametrize("kind", ["database", "filesystem"])
def test_unreferenced_blobs_go_after_their_grace(database, tmp_path, kind, keeper):
    blobs = blob_kinds(tmp_path)[kind == "filesystem"]
    replaced = put_file(database, blobs, "a", b"first version")
    kept = put_file(database, blobs, "a", b"second version")  # replaces the first
    shared = put_file(database, blobs, "b", b"first version!")
    with database.write() as s:
        s.execute(update(orm.Blob).values(created_at=utcnow() - timedelta(hours=2)))
    young = put_file(database, blobs, "c", b"young")
    files_put = put_file(database, blobs, "c", b"young, replaced")
    hk = keeper(database, blobs, blob_grace_s=3600)

    done = hk.run_once()

    assert done is not None
    assert (done["blobs"], done["blob_bytes"]) == (1, len(b"first version"))
    with database.read() as s:
        left = set(s.scalars(select(orm.Blob.sha256)))
        chunks = set(s.scalars(select(orm.BlobChunk.sha256)))
        assert left == {kept, shared, young, files_put}
        assert b"".join(blobs.read(s, kept, 0, 14)) == b"second version"
    if isinstance(blobs, FilesystemBlobs):
        assert not blobs.path(replaced).exists()
        assert blobs.path(kept).exists()
    else:
        assert replaced not in chunks
        assert kept in chunks


def test_stray_files_of_the_blob_directory_go_after_the_grace(database, tmp_path, keeper):
    blobs = FilesystemBlobs(tmp_path / "blobs", 4)
    kept = put_file(database, blobs, "a", b"kept")
    stray = "ab" * 32
    aside = blobs.path(stray).parent / "tmpwritten"
    for path in (blobs.path(stray), aside):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"left by a rolled-back write")

    done = keeper(database, blobs).run_once(utcnow() + LATER)

    assert done is not None
    assert done["blob_files"] == 2
    assert not blobs.path(stray).exists()
    assert not aside.exists()
    assert blobs.path(kept).exists()


@pytest.mark.parametrize("kind", ["database", "filesystem"])
def test_a_blob_being_published_is_never_collected(database, tmp_path, kind, keeper):
    """An old blob no file points at is written again by an upload whose transaction is
    still open when the pass runs: the pass waits on the content's lock, then keeps it."""
    blobs = blob_kinds(tmp_path)[kind == "filesystem"]
    data = b"published twice"
    digest = put_file(database, blobs, "a", data)
    put_file(database, blobs, "a", b"something else")  # the blob is unreferenced now
    with database.write() as s:
        s.execute(update(orm.Blob).values(created_at=utcnow() - LATER))
        nodes.create_node(s, NodeCreate(id="b", name="B"), actor=SYSTEM)
    written, release = threading.Event(), threading.Event()

    def upload() -> None:
        with database.write() as s:
            files.put(s, blobs, "b", 2, name="f.bin", media_type="x/y", data=data)
            written.set()
            release.wait(10)

    writer = threading.Thread(target=upload)
    writer.start()
    assert written.wait(10)
    outcome: list[Any] = []
    pass_ = threading.Thread(target=lambda: outcome.append(keeper(database, blobs).run_once()))
    pass_.start()
    pass_.join(0.5)  # the pass is waiting: the writer holds the content's lock
    release.set()
    writer.join(10)
    pass_.join(30)

    assert outcome
    assert outcome[0]["blobs"] == 0
    with database.read() as s:
        assert b"".join(blobs.read(s, digest, 0, len(data))) == data


def test_one_process_at_a_time_holds_the_housekeeping_lease(backend, tmp_path, keeper):
    with fresh_database_url(backend, tmp_path) as url:
        one, two = (Database(make_engine(Settings(database_url=url))) for _ in range(2))
        first, second = keeper(one, DatabaseBlobs(64)), keeper(two, DatabaseBlobs(64))
        try:
            assert first.run_once() is not None
            assert second.run_once() is None  # the first holds the lease
            first.leases.close()  # the holder stops (or dies): the next takes over
            assert second.run_once() is not None
        finally:
            first.leases.close()
            second.leases.close()
            one.dispose()
            two.dispose()
