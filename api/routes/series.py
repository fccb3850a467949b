"""Time series of network variables: raw points or aligned buckets, as JSON, CSV or Arrow
(api.series_formats)."""

from __future__ import annotations

import re
from datetime import datetime, timedelta
from typing import Annotated, Any

from fastapi import Query, Request, Response

from api.auth import READ, CallerDep, require_nodes
from api.deps import Cursor, SessionDep, SettingsDep
from api.responses import link_to
from api.routes import resource_router
from api.series_formats import ARROW, CSV, Read, SeriesAnswer, Wanted, answer
from lom.access import Principal
from lom.errors import Invalid, OverBudget
from lom.pages import decode_cursor, encode_cursor, not_a_cursor
from lom.types import Identifier, NodeId
from storage import series
from storage.config import Settings
from storage.series import Agg
from storage.types import utcnow
from storage.values import micros

router = resource_router(tags=["network variables"])

_EVERY = re.compile(r"(?P<n>[1-9][0-9]{0,6})(?P<unit>ms|s|m|h|d)")
_UNITS_US = {"ms": 1_000, "s": 1_000_000, "m": 60_000_000, "h": 3_600_000_000, "d": 86_400_000_000}
DEFAULT_SPAN = timedelta(hours=1)
_AGGS = "|".join(a.value for a in Agg)
MAX_SERIES = 100
"""Series one ``GET /series`` reads at most."""

From = Annotated[
    datetime | None,
    Query(alias="from", description="Start of the range, inclusive (default: an hour before to)"),
]
To = Annotated[datetime | None, Query(description="End of the range, exclusive (default: now)")]
Every = Annotated[
    str | None,
    Query(
        pattern=f"^{_EVERY.pattern}$",
        description="Bucket width (1s, 10s, 1m, 1h, 1d ...): aligned buckets instead of points",
    ),
]
Aggs = Annotated[
    str,
    Query(
        pattern=rf"^({_AGGS})(,({_AGGS}))*$",
        description="With every: the aggregates of each bucket, comma-separated",
    ),
]
Limit = Annotated[int | None, Query(ge=1, description="Raw points at most (a setting's bound)")]


def wanted(
    settings: Settings,
    from_: datetime | None,
    to: datetime | None,
    every: str | None,
    agg: str,
    limit: int | None,
    after_us: int | None = None,
    count: int = 1,
) -> Wanted:
    """The read's range and shape for ``count`` series, checked against the settings'
    bounds (which hold for the whole read); ``after_us``: a cursor's point, the range
    starting just after it."""
    for name, moment in (("from", from_), ("to", to)):
        if moment is not None and moment.tzinfo is None:
            raise Invalid(f"{name} needs a time zone (Z or +00:00)", loc=(name,), part="query")
    end = to or utcnow()
    try:
        start = from_ or end - DEFAULT_SPAN
    except OverflowError:  # to at the very start of the calendar
        start = datetime.min.replace(tzinfo=end.tzinfo)
    if start > end:
        raise Invalid("from is after to", loc=("from",), part="query")
    every_us = None
    if every is not None:
        found = _EVERY.fullmatch(every)
        assert found is not None  # the query's pattern
        every_us = int(found["n"]) * _UNITS_US[found["unit"]]
        asked = count * -(-(micros(end) - micros(start)) // every_us)
        if asked > settings.series_max_buckets:
            raise OverBudget(
                f"{asked} buckets asked; at most {settings.series_max_buckets} a read "
                "(LOM_SERIES_MAX_BUCKETS): widen every or narrow the range",
                loc=("every",),
                part="query",
            )
    if limit is not None and limit > settings.series_max_points:
        raise OverBudget(
            f"at most {settings.series_max_points} points a read (LOM_SERIES_MAX_POINTS)",
            loc=("limit",),
            part="query",
        )
    aggs = tuple(dict.fromkeys(Agg(a) for a in agg.split(",")))
    from_us = micros(start) if after_us is None else max(micros(start), after_us + 1)
    each = limit or max(1, settings.series_max_points // count)
    return Wanted(from_us, micros(end), every_us, aggs, each)


def after_cursor(cursor: str | None) -> int | None:
    """The time (µs) of the last point a cursor of ours was given after."""
    if cursor is None:
        return None
    key = decode_cursor(cursor)
    try:
        return int(key)
    except ValueError:
        raise not_a_cursor() from None


def read(session: Any, caller: Principal, node: str, nv: str, want: Wanted) -> Read:
    require_nodes(session, caller, {"node": node})
    found = series.series_of(session, node, nv)
    if want.every_us is not None:
        buckets = series.buckets(
            session, found.series, want.from_us, want.to_us, want.every_us, want.aggs
        )
        return Read(node, nv, buckets=buckets)
    points = series.points(session, found, want.from_us, want.to_us, want.limit + 1)
    kept = points[: want.limit]
    after = encode_cursor(str(kept[-1].t_us)) if len(points) > want.limit else None
    return Read(node, nv, points=kept, next_cursor=after)


_FORMATS: dict[int | str, dict[str, Any]] = {200: {"content": {CSV: {}, ARROW: {}}}}


@router.get(
    "/nodes/{node_id}/nv/{name}/series",
    response_model=SeriesAnswer,
    dependencies=[READ],
    responses=_FORMATS,
)
def get_series(
    request: Request,
    session: SessionDep,
    caller: CallerDep,
    settings: SettingsDep,
    node_id: NodeId,
    name: Identifier,
    from_: From = None,
    to: To = None,
    every: Every = None,
    agg: Aggs = "mean",
    limit: Limit = None,
    cursor: Cursor = None,
) -> Response:
    """The variable's values over ``[from, to)``: raw points in time order, at most
    ``limit`` (``next_cursor``, and a ``Link: rel="next"`` header, go on after the last),
    or with ``every``, aligned buckets with each of ``agg``.  JSON, CSV (``Accept:
    text/csv``) or Apache Arrow IPC (``Accept: application/vnd.apache.arrow.stream``)."""
    want = wanted(settings, from_, to, every, agg, limit, after_cursor(cursor))
    found = read(session, caller, node_id, name, want)
    return answer(request, [found], want, single=True, headers=link_to(request, found.next_cursor))


@router.get("/series", dependencies=[READ], responses=_FORMATS)
def get_many_series(
    request: Request,
    session: SessionDep,
    caller: CallerDep,
    settings: SettingsDep,
    node: Annotated[list[NodeId], Query(description="A node of each series, in turn")],
    nv: Annotated[list[Identifier], Query(description="Its variable, in the same turn")],
    from_: From = None,
    to: To = None,
    every: Every = None,
    agg: Aggs = "mean",
) -> Response:
    """Several series at once, the n-th ``node`` with the n-th ``nv``, each as
    ``GET /nodes/{node}/nv/{nv}/series`` answers it.  ``LOM_SERIES_MAX_POINTS`` and
    ``LOM_SERIES_MAX_BUCKETS`` bound the whole read, shared by the series: a series cut
    short has a ``next_cursor`` to go on with there."""
    if len(node) != len(nv):
        raise Invalid("give one nv for each node", loc=("nv",), part="query")
    if len(node) > MAX_SERIES:
        raise OverBudget(f"at most {MAX_SERIES} series a read", loc=("node",), part="query")
    want = wanted(settings, from_, to, every, agg, None, count=len(node))
    reads = [read(session, caller, n, v, want) for n, v in zip(node, nv, strict=True)]
    return answer(request, reads, want, single=False)
