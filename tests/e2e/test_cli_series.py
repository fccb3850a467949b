"""``lom series`` against a real server: a table, CSV and Arrow, points and buckets."""

import csv
import io
from datetime import UTC, datetime, timedelta

import httpx
import pyarrow as pa
import pytest
from typer.testing import CliRunner

from api.cli import app

pytestmark = pytest.mark.e2e
runner = CliRunner()
T0 = datetime(2026, 12, 1, 8, 0, tzinfo=UTC)


def test_points_and_buckets_in_three_forms(server):
    values = [
        {
            "node": "elma-leg-l1",
            "nv": "nvoAlphaPos",
            "value": float(k),
            "t": (T0 + timedelta(seconds=10 * k)).isoformat(),
        }
        for k in range(12)
    ]
    answer = httpx.post(
        f"{server}/api/v1/values",
        json=values,
        headers={"Authorization": f"Bearer {server.token}"},
    )
    assert answer.status_code == 200, answer.text
    assert answer.json()["applied"] == 12
    span = ["--from", T0.isoformat(), "--to", (T0 + timedelta(minutes=2)).isoformat()]
    where = ["elma-leg-l1", "nvoAlphaPos", *span, "--server", server]

    table = runner.invoke(app, ["series", *where])
    assert table.exit_code == 0, table.output
    assert "11.0" in table.output
    assert "rest" in table.output

    text = runner.invoke(app, ["series", *where, "--csv"])
    assert text.exit_code == 0, text.output
    rows = list(csv.DictReader(io.StringIO(text.stdout)))
    assert [float(r["value"]) for r in rows] == [float(k) for k in range(12)]

    buckets = runner.invoke(
        app, ["series", *where, "--every", "1m", "--agg", "mean,count", "--arrow"]
    )
    assert buckets.exit_code == 0, buckets.output
    read = pa.ipc.open_stream(buckets.stdout_bytes).read_all()
    assert read.column("count").to_pylist() == [6, 6]
    assert read.column("mean").to_pylist() == [2.5, 8.5]

    refused = runner.invoke(app, ["series", *where, "--every", "fortnightly"])
    assert refused.exit_code == 1
    assert "422" in refused.output
