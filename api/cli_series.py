"""``lom series``: a network variable's time series from a running server, as a table, CSV
or Arrow."""

from __future__ import annotations

import sys
from datetime import datetime
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from api.cli_http import Server, Token, client, fail_on_error, send

ARROW = "application/vnd.apache.arrow.stream"


def series(
    node: str,
    nv: str,
    since: Annotated[
        datetime | None, typer.Option("--from", help="Start, inclusive (default: an hour ago)")
    ] = None,
    until: Annotated[datetime | None, typer.Option("--to", help="End, exclusive")] = None,
    every: Annotated[str | None, typer.Option(help="Bucket width: 1s, 10s, 1m, 1h ...")] = None,
    agg: Annotated[str, typer.Option(help="With --every: mean,min,max,first,last,count")] = (
        "mean"
    ),
    limit: Annotated[int | None, typer.Option(help="Raw points at most")] = None,
    csv: Annotated[bool, typer.Option("--csv", help="CSV on stdout")] = False,
    arrow: Annotated[bool, typer.Option("--arrow", help="Arrow IPC stream on stdout")] = False,
    server: Server = None,
    token: Token = None,
) -> None:
    """A variable's values over a time range: raw points, or buckets with --every."""
    if csv and arrow:
        raise typer.BadParameter("--csv or --arrow, not both")
    params: dict[str, str | int] = {"agg": agg}
    for name, moment in (("from", since), ("to", until)):
        if moment is not None:  # a time without a zone is the machine's local time
            params[name] = moment.astimezone().isoformat()
    if every is not None:
        params["every"] = every
    if limit is not None:
        params["limit"] = limit
    accept = ARROW if arrow else "text/csv" if csv else "application/json"
    with client(server, token) as c:
        response = send(
            c, "GET", f"/nodes/{node}/nv/{nv}/series", params=params, headers={"accept": accept}
        )
        fail_on_error(response)
    if arrow or csv:
        sys.stdout.buffer.write(response.content)
        return
    body = response.json()
    if "buckets" in body:
        names = agg.split(",")
        table = Table("t", *names)
        for bucket in body["buckets"]:
            table.add_row(bucket["t"], *(_shown(bucket[name]) for name in names))
    else:
        table = Table("t", "value", "source")
        for point in body["items"]:
            table.add_row(point["t"], _shown(point["value"]), point["source"])
    Console().print(table)
    if body.get("next_cursor"):
        Console(stderr=True).print("(more points follow: narrow the range or raise --limit)")


def _shown(value: object) -> str:
    return "" if value is None else str(value)
