"""Rollups behind their mark: live points wait in the raw table for the catch-up, late ones
join their windows as they are written, and buckets agree with numpy over the raw points
wherever the mark stands."""

from datetime import datetime, timedelta

import numpy as np
import pytest
from sqlalchemy import select

from lom.access import SYSTEM
from sim_bridge.seed import seed
from storage import orm, rollups, series, values
from storage.series import Agg
from storage.types import utcnow

LEG, NV = "elma-leg-l1", "nvoAlphaPos"
MINUTE, HOUR = 60_000_000, 3_600_000_000


@pytest.fixture
def seeded(session, app):
    seed(session, app.state.services.blobs)


def _next_hour(t: datetime) -> datetime:
    return t.replace(minute=0, second=0, microsecond=0) + timedelta(hours=1)


T0 = _next_hour(utcnow()) + timedelta(hours=1)
"""Where the test's points start: an hour after the database's mark (made with it)."""


def report(session, points):
    """``(t, value)`` pairs as one live batch, at a clock just past the last of them."""
    done = values.ingest(
        session,
        [values.Value(LEG, NV, v, t) for t, v in points],
        actor=SYSTEM,
        may_set=values.BOTH,
        source="sim",
        now=max(t for t, _ in points),
        max_future=timedelta(0),
        deliver=False,
    )
    assert not done.refused
    return [(values.micros(t), a.value) for (t, _), a in zip(points, done.applied, strict=True)]


@pytest.fixture
def reported(session, seeded):
    """Ten minutes of irregular points, minute 4 to 6 empty; ``(t_us, value)`` as stored."""
    rng = np.random.default_rng(11)
    seconds = np.sort(rng.uniform(0, 600, 240))
    seconds = seconds[(seconds < 240) | (seconds >= 360)]
    stored = report(
        session,
        [
            (T0 + timedelta(seconds=float(s)), float(v))
            for s, v in zip(seconds, rng.uniform(-40, 40, seconds.size), strict=True)
        ],
    )
    return dict(stored)


def windows(session):
    r = orm.SeriesRollup
    return session.execute(
        select(r.width_us, r.t_us, r.n, r.n_num, r.total, r.low, r.high, r.first, r.last)
        .join(orm.Series, orm.Series.pk == r.series)
        .join(orm.Node, orm.Node.pk == orm.Series.node_pk)
        .where(orm.Node.id == LEG, orm.Series.name == NV)
        .order_by(r.width_us, r.t_us)
    ).all()


def expected(points: dict[int, float], from_us: int, to_us: int, every_us: int):
    t = np.array(sorted(points))
    v = np.array([points[k] for k in sorted(points)])
    out = []
    for left in range(from_us, to_us, every_us):
        inside = (t >= left) & (t < min(left + every_us, to_us))
        if not inside.any():
            out.append((0, None, None, None, None, None))
            continue
        got = v[inside]
        out.append((int(inside.sum()), got.mean(), got.min(), got.max(), got[0], got[-1]))
    return out


AGGS = [Agg.count, Agg.mean, Agg.min, Agg.max, Agg.first, Agg.last]
RANGES = [  # (from, to, every) in µs past T0
    (0, 10 * MINUTE, MINUTE),  # a bucket a 1 min window
    (0, 10 * MINUTE, 2 * MINUTE),  # two windows a bucket
    (0, HOUR, HOUR),  # the 1 h window
    (0, 2 * HOUR, HOUR),
    (30_000_000, 590_000_000, 45_000_000),  # unaligned: the points alone
]


def assert_buckets_agree(session, points):
    found = series.series_of(session, LEG, NV).series
    start = values.micros(T0)
    for lo, hi, every in RANGES:
        got = series.buckets(session, found, start + lo, start + hi, every, AGGS)
        rows = list(zip(*(got.columns[agg] for agg in AGGS), strict=True))
        for row, want in zip(rows, expected(points, start + lo, start + hi, every), strict=True):
            assert row[0] == want[0], (lo, hi, every)
            assert row[1:] == pytest.approx(want[1:]), (lo, hi, every)


def test_live_points_wait_for_the_catch_up_and_read_the_same_before_and_after(session, reported):
    assert windows(session) == []  # after the mark: in the raw points alone
    assert_buckets_agree(session, reported)
    start = values.micros(T0)
    # part of the way: two windows whole, the third cut across, the rest to come
    written, reached = rollups.catch_up(session, start + 150_500_000, HOUR)
    assert reached
    assert written == 3 + 1  # the 1 min windows of minutes 0 to 2, and the hour's
    assert rollups.read_mark(session) == start + 150_500_000
    assert_buckets_agree(session, reported)
    rollups.catch_up(session, start + 2 * HOUR, HOUR)
    assert_buckets_agree(session, reported)


def test_caught_up_windows_equal_numpy_over_their_points(session, reported):
    start = values.micros(T0)
    rollups.catch_up(session, start + 100_000_000, HOUR)  # in two steps, the first cut across
    rollups.catch_up(session, start + HOUR, HOUR)
    t = np.array(sorted(reported))
    v = np.array([reported[k] for k in sorted(reported)])
    want = []
    for width in (MINUTE, HOUR):
        for left in sorted({int(k) - int(k) % width for k in t}):
            got = v[(t >= left) & (t < left + width)]
            want.append((width, left, got.size, got.size, got.sum(), got.min(), got.max()))
            want[-1] += (got[0], got[-1])
    stored = windows(session)
    assert [row[:4] for row in stored] == [row[:4] for row in want]
    assert [x for row in stored for x in row[4:]] == pytest.approx(
        [float(x) for row in want for x in row[4:]]
    )


def test_a_long_backlog_is_caught_up_in_steps(session, reported):
    start = values.micros(T0)
    steps = []
    while True:
        _, reached = rollups.catch_up(session, start + HOUR, 2 * MINUTE)
        steps.append(rollups.read_mark(session))
        if reached:
            break
    first = min(reported)
    assert steps[0] == first - 1 + 2 * MINUTE  # a step's stretch starts at its first point
    assert steps[-1] == start + HOUR
    assert len(steps) > 3
    assert_buckets_agree(session, reported)


def test_a_late_point_joins_its_windows_as_it_is_written(session, reported):
    start = values.micros(T0)
    rollups.catch_up(session, start + HOUR, HOUR)
    before = windows(session)
    again = sorted(reported)[7]  # a time the series holds: the old value is replaced
    late = T0 + timedelta(seconds=270)  # a new time, in the empty minute 4
    stored = report(
        session,
        [(values.from_micros(again), 39.0), (late, -12.5)],
    )
    reported.update(stored)
    after = windows(session)
    assert len(after) == len(before) + 1  # minute 4's window, new
    assert_buckets_agree(session, reported)


def test_a_point_after_the_mark_sent_again_is_replaced_before_any_window_holds_it(
    session, reported
):
    again = sorted(reported)[3]
    reported.update(report(session, [(values.from_micros(again), 1.0)]))
    assert windows(session) == []
    rollups.catch_up(session, values.micros(T0) + HOUR, HOUR)
    assert_buckets_agree(session, reported)
