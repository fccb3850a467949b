"""A series read, and its answer as JSON, CSV or Apache Arrow IPC, as the Accept header asks."""

from __future__ import annotations

import csv
import io
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from enum import StrEnum
from typing import Any

import orjson
import pyarrow as pa
from pydantic import ConfigDict, Field
from starlette.requests import Request
from starlette.responses import Response

from lom.types import Model
from storage import series
from storage.series import Agg
from storage.types import JSON_TIMES, json_datetime
from storage.values import from_micros, number_of

ARROW = "application/vnd.apache.arrow.stream"
CSV = "text/csv"
JSON = "application/json"


class PointOut(Model):
    t: datetime
    value: Any = Field(description="As it was stored, in its type's form")
    source: str = Field(description="How it came: rest, mqtt, sim or emulated")


class OneSeries(Model):
    """Which series, over ``[from, to)``."""

    model_config = ConfigDict(populate_by_name=True)

    node: str
    nv: str
    from_: datetime = Field(alias="from")
    to: datetime


class SeriesPoints(OneSeries):
    """A series' raw points, a page at a time."""

    items: list[PointOut]
    next_cursor: str | None = Field(description="Goes on after the last point; None: the end")


class BucketOut(Model):
    model_config = ConfigDict(extra="allow")

    t: datetime = Field(description="Where the bucket starts; each aggregate asked follows")


class SeriesBuckets(OneSeries):
    """A series in aligned buckets, every one of them."""

    every_s: float
    buckets: list[BucketOut]


SeriesAnswer = SeriesPoints | SeriesBuckets
"""The JSON answer of one series, as OpenAPI documents it (rendered by :func:`answer`)."""


@dataclass(frozen=True, slots=True)
class Wanted:
    """What a series read asks: the range, and buckets or points."""

    from_us: int
    to_us: int
    every_us: int | None
    aggs: tuple[Agg, ...]
    limit: int


@dataclass(slots=True)
class Read:
    """One series' answer: its points, or its buckets."""

    node: str
    nv: str
    points: list[series.Point] | None = None
    buckets: series.Buckets | None = None
    next_cursor: str | None = None
    """Points past the limit remain: the read that goes on from the last one (its ``cursor``)."""


def _columns(reads: list[Read], want: Wanted) -> dict[str, list[Any]]:
    """The reads as one table's columns (node, nv, t, then the values)."""
    columns: dict[str, list[Any]] = {"node": [], "nv": [], "t": []}
    if want.every_us is not None:
        columns.update({agg.value: [] for agg in want.aggs})
        for r in reads:
            if r.buckets is None:
                continue
            count = len(r.buckets)
            columns["node"] += [r.node] * count
            columns["nv"] += [r.nv] * count
            columns["t"] += r.buckets.t_us
            for agg, values in r.buckets.columns.items():
                columns[agg.value] += values
        return columns
    columns.update({"value": [], "source": []})
    for r in reads:
        for p in r.points or ():
            columns["node"].append(r.node)
            columns["nv"].append(r.nv)
            columns["t"].append(p.t_us)
            columns["value"].append(p.value)
            columns["source"].append(p.source)
    return columns


def _json(reads: list[Read], want: Wanted, single: bool) -> bytes:
    def one(r: Read) -> dict[str, Any]:
        body: dict[str, Any] = {
            "node": r.node,
            "nv": r.nv,
            "from": json_datetime(from_micros(want.from_us)),
            "to": json_datetime(from_micros(want.to_us)),
        }
        if r.buckets is not None:
            body["every_s"] = (want.every_us or 0) / 1e6
            keys = ("t", *(agg.value for agg in r.buckets.columns))
            times = r.buckets.times()  # orjson writes them
            body["buckets"] = [
                dict(zip(keys, row, strict=True))
                for row in zip(times, *r.buckets.columns.values(), strict=True)
            ]
        else:
            body["items"] = [
                {"t": json_datetime(from_micros(p.t_us)), "value": p.value, "source": p.source}
                for p in r.points or ()
            ]
            body["next_cursor"] = r.next_cursor
        return body

    body = one(reads[0]) if single else {"items": [one(r) for r in reads]}
    return orjson.dumps(body, option=JSON_TIMES)


def _csv(reads: list[Read], want: Wanted, single: bool) -> bytes:
    columns = _columns(reads, want)
    columns["t"] = [json_datetime(from_micros(t)) for t in columns["t"]]
    if "value" in columns:
        columns["value"] = [orjson.dumps(v).decode() for v in columns["value"]]
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows(zip(*columns.values(), strict=True))
    return out.getvalue().encode()


def _arrow(reads: list[Read], want: Wanted, single: bool) -> bytes:
    columns = _columns(reads, want)
    arrays: dict[str, pa.Array] = {
        "node": pa.array(columns.pop("node"), pa.string()),
        "nv": pa.array(columns.pop("nv"), pa.string()),
        "t": pa.array(columns.pop("t"), pa.timestamp("us", tz="UTC")),
    }
    if want.every_us is not None:
        for name, values in columns.items():
            kind = pa.int64() if name == Agg.count.value else pa.float64()
            arrays[name] = pa.array(values, kind)
    else:  # the value as JSON text (a structure stays whole), and as the number it reads as
        arrays["num"] = pa.array([number_of(v) for v in columns["value"]], pa.float64())
        arrays["value"] = pa.array(
            [orjson.dumps(v).decode() for v in columns["value"]], pa.string()
        )
        arrays["source"] = pa.array(columns["source"], pa.string())
    table = pa.table(arrays)
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return bytes(sink.getvalue().to_pybytes())


class Format(StrEnum):
    json = JSON
    csv = CSV
    arrow = ARROW


_RENDER: dict[Format, Callable[[list[Read], Wanted, bool], bytes]] = {
    Format.json: _json,
    Format.csv: _csv,
    Format.arrow: _arrow,
}


def negotiated(request: Request) -> Format:
    """The format the Accept header prefers among ours (JSON when it names none of them)."""
    accept = request.headers.get("accept", "")
    best, weight = Format.json, 0.0
    for part in accept.split(","):
        media, *params = (p.strip() for p in part.split(";"))
        q = 1.0
        for param in params:
            key, _, value = param.partition("=")
            if key.strip() == "q":
                try:
                    q = float(value)
                except ValueError:
                    q = 0.0
        if media in Format.__members__.values() and q > weight:
            best, weight = Format(media), q
    return best


def answer(
    request: Request,
    reads: list[Read],
    want: Wanted,
    *,
    single: bool,
    headers: dict[str, str] | None = None,
) -> Response:
    chosen = negotiated(request)
    body = _RENDER[chosen](reads, want, single)
    return Response(body, media_type=chosen.value, headers=headers)
