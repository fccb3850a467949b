"""Series over HTTP: raw points and buckets agree with an independent computation, in JSON,
CSV and Arrow, and bad ranges are refused naming the parameter."""

import csv
import io
from datetime import UTC, datetime, timedelta

import numpy as np
import pyarrow as pa
import pytest

from tests.conftest import api_client
from tests.factories import block, create, nv, problem_fields

pytestmark = pytest.mark.anyio
T0 = datetime(2026, 12, 1, 12, 0, tzinfo=UTC)


async def _sensor(client):
    return await create(
        client,
        blocks=[block("s", nv("nvoTemp", "out", "SNVT_temp_p"), nv("nviSet", "in", "SNVT_temp_p"))],
    )


def iso(t):
    return t.isoformat().replace("+00:00", "Z")


async def _report(client, node, points):
    answer = await client.post(
        "/values",
        json=[{"node": node, "nv": "nvoTemp", "value": v, "t": iso(t)} for t, v in points],
    )
    assert answer.status_code == 200, answer.text
    assert answer.json()["refused"] == []


@pytest.fixture
async def reported(client):
    sensor = await _sensor(client)
    rng = np.random.default_rng(7)
    # irregular times over 10 minutes, a gap from minute 4 to 6, values quantised by the type
    seconds = np.sort(rng.uniform(0, 600, 300))
    seconds = seconds[(seconds < 240) | (seconds >= 360)]
    values = np.round(rng.uniform(10, 30, seconds.size), 2)
    points = [
        (T0 + timedelta(seconds=float(s)), float(v)) for s, v in zip(seconds, values, strict=True)
    ]
    await _report(client, sensor["id"], points)
    raw = (
        await client.get(
            f"/nodes/{sensor['id']}/nv/nvoTemp/series",
            params={"from": iso(T0), "to": iso(T0 + timedelta(minutes=10)), "limit": 1000},
        )
    ).json()
    return sensor["id"], raw["items"]


async def test_raw_points_come_back_in_time_order_with_their_source(client, reported):
    node, points = reported
    times = [p["t"] for p in points]
    assert times == sorted(times)
    assert len(times) == len(set(times))
    assert {p["source"] for p in points} == {"rest"}
    # a page at a time, by the cursor in the body or the Link header
    params = {"from": iso(T0), "to": iso(T0 + timedelta(minutes=10)), "limit": 100}
    first = await client.get(f"/nodes/{node}/nv/nvoTemp/series", params=params)
    page = first.json()
    assert page["items"] == points[:100]
    walked = list(page["items"])
    link = first.headers["link"]
    while page["next_cursor"] is not None:
        following = await client.get(link.split(">")[0].lstrip("<").removeprefix("/api/v1"))
        page = following.json()
        walked += page["items"]
        link = following.headers.get("link", "")
    assert walked == points
    bad = await client.get(
        f"/nodes/{node}/nv/nvoTemp/series", params={**params, "cursor": "not one"}
    )
    assert bad.status_code == 422
    assert problem_fields(bad) == ["cursor"]


@pytest.mark.parametrize(
    ("every_s", "start_s", "end_s"),
    [
        (60, 30, 590),  # from the points: no rollup is aligned with the range
        (45, 30, 590),
        (120, 0, 600),  # from the 1 min rollup
        (60, 0, 600),
        (3600, 0, 3600),  # from the 1 h rollup
        (1, 100, 130),
    ],
)
async def test_buckets_equal_numpy_over_the_raw_points(client, reported, every_s, start_s, end_s):
    node, points = reported
    start, end = T0 + timedelta(seconds=start_s), T0 + timedelta(seconds=end_s)
    got = (
        await client.get(
            f"/nodes/{node}/nv/nvoTemp/series",
            params={
                "from": iso(start),
                "to": iso(end),
                "every": f"{every_s}s",
                "agg": "mean,min,max,first,last,count",
            },
        )
    ).json()["buckets"]
    t = np.array([datetime.fromisoformat(p["t"]).timestamp() for p in points])
    v = np.array([p["value"] for p in points])
    edges = np.arange(start.timestamp(), end.timestamp(), every_s)
    assert [datetime.fromisoformat(b["t"]).timestamp() for b in got] == pytest.approx(list(edges))
    for bucket, left in zip(got, edges, strict=True):
        inside = (t >= left) & (t < min(left + every_s, end.timestamp()))
        assert bucket["count"] == int(inside.sum())
        if not inside.any():  # the gap: an empty bucket, answered
            assert [bucket[a] for a in ("mean", "min", "max", "first", "last")] == [None] * 5
            continue
        assert bucket["mean"] == pytest.approx(v[inside].mean())
        assert (bucket["min"], bucket["max"]) == (v[inside].min(), v[inside].max())
        assert (bucket["first"], bucket["last"]) == (v[inside][0], v[inside][-1])
    assert any(b["count"] == 0 for b in got) or every_s in (1, 3600)  # the gap, if it fits


async def test_a_point_sent_again_replaces_the_old_one_in_the_buckets_too(client, reported):
    node, points = reported
    again = points[5]
    await _report(client, node, [(datetime.fromisoformat(again["t"]), 99.0)])
    raw = (
        await client.get(
            f"/nodes/{node}/nv/nvoTemp/series",
            params={"from": iso(T0), "to": iso(T0 + timedelta(minutes=10)), "limit": 1000},
        )
    ).json()["items"]
    assert len(raw) == len(points)
    assert raw[5]["value"] == 99.0
    for every in ("1m", "2m"):  # from the 1 min rollup, computed again for that window
        got = (
            await client.get(
                f"/nodes/{node}/nv/nvoTemp/series",
                params={
                    "from": iso(T0),
                    "to": iso(T0 + timedelta(minutes=10)),
                    "every": every,
                    "agg": "count,max",
                },
            )
        ).json()["buckets"]
        assert sum(b["count"] for b in got) == len(points)
        assert max(b["max"] for b in got if b["max"] is not None) == 99.0


async def test_csv_and_arrow_read_back(client, reported):
    node, points = reported
    params = {"from": iso(T0), "to": iso(T0 + timedelta(minutes=10)), "limit": 1000}
    path = f"/nodes/{node}/nv/nvoTemp/series"
    text = await client.get(path, params=params, headers={"accept": "text/csv"})
    assert text.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(text.text)))
    assert [float(r["value"]) for r in rows] == [p["value"] for p in points]
    assert {r["node"] for r in rows} == {node}
    arrow = await client.get(
        path, params=params, headers={"accept": "application/vnd.apache.arrow.stream"}
    )
    table = pa.ipc.open_stream(arrow.content).read_all()
    assert table.column("num").to_pylist() == [p["value"] for p in points]
    assert table.schema.field("t").type == pa.timestamp("us", tz="UTC")
    assert [t.isoformat() for t in table.column("t").to_pylist()] == [
        datetime.fromisoformat(p["t"]).isoformat() for p in points
    ]
    buckets = await client.get(
        path,
        params={**params, "every": "1m", "agg": "count,mean"},
        headers={"accept": "application/vnd.apache.arrow.stream"},
    )
    table = pa.ipc.open_stream(buckets.content).read_all()
    assert sum(table.column("count").to_pylist()) == len(points)


async def test_several_series_at_once(client, reported):
    node, points = reported
    other = await _sensor(client)
    await _report(client, other["id"], [(T0, 20.0)])
    got = await client.get(
        "/series",
        params={
            "node": [node, other["id"]],
            "nv": ["nvoTemp", "nvoTemp"],
            "from": iso(T0),
            "to": iso(T0 + timedelta(minutes=10)),
        },
    )
    assert got.status_code == 200, got.text
    items = got.json()["items"]
    assert [len(i["items"]) for i in items] == [len(points), 1]


async def test_the_bounds_hold_for_a_read_of_several_series_together(
    app_with, admin_token, database
):
    app = app_with(series_max_points=10, series_max_buckets=20)
    async with api_client(app, admin_token) as c:
        sensor = await _sensor(c)
        await _report(c, sensor["id"], [(T0 + timedelta(seconds=k), 20.0) for k in range(12)])
        span = {"from": iso(T0), "to": iso(T0 + timedelta(minutes=1))}
        both = {"node": [sensor["id"]] * 2, "nv": ["nvoTemp"] * 2, **span}
        got = (await c.get("/series", params=both)).json()["items"]
        assert [len(i["items"]) for i in got] == [5, 5]  # the read's 10, shared
        assert all(i["next_cursor"] is not None for i in got)
        one = await c.get(
            f"/nodes/{sensor['id']}/nv/nvoTemp/series", params={**span, "every": "3s"}
        )
        assert one.status_code == 200
        refused = await c.get("/series", params={**both, "every": "3s"})  # 2 x 20 buckets
        assert refused.status_code == 422
        assert problem_fields(refused) == ["every"]


@pytest.mark.parametrize(
    ("params", "status", "field"),
    [
        ({"from": "2026-12-01T13:00:00Z", "to": "2026-12-01T12:00:00Z"}, 422, "from"),
        (
            {"from": "2026-01-01T00:00:00Z", "to": "2026-12-01T00:00:00Z", "every": "1s"},
            422,
            "every",
        ),
        ({"every": "fortnightly"}, 422, "every"),
        ({"agg": "median"}, 422, "agg"),
        ({"limit": 10_000_000}, 422, "limit"),
        ({"from": "2026-12-01T12:00:00"}, 422, "from"),
    ],
)
async def test_bad_ranges_name_the_parameter(client, params, status, field):
    sensor = await _sensor(client)
    got = await client.get(f"/nodes/{sensor['id']}/nv/nvoTemp/series", params=params)
    assert got.status_code == status, got.text
    assert problem_fields(got) == [field]


async def test_an_unknown_variable_or_node_is_404(client):
    sensor = await _sensor(client)
    assert (await client.get(f"/nodes/{sensor['id']}/nv/nvoNope/series")).status_code == 404
    assert (await client.get("/nodes/nobody/nv/nvoTemp/series")).status_code == 404
    empty = await client.get(f"/nodes/{sensor['id']}/nv/nvoTemp/series")
    assert empty.json()["items"] == []
