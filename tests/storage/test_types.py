"""storage.types: times written as pydantic writes them in a stored document."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta, timezone

import orjson
from hypothesis import given
from hypothesis import strategies as st
from pydantic import TypeAdapter

from storage.types import JSON_TIMES, json_datetime

_PYDANTIC = TypeAdapter(datetime)
zones = st.sampled_from(
    [
        UTC,
        timezone(timedelta(0)),
        timezone(timedelta(hours=5, minutes=30)),
        timezone(-timedelta(hours=8)),
    ]
)


@given(st.datetimes(timezones=st.none() | zones))
def test_a_time_is_written_as_pydantic_writes_it(moment):
    pydantic = _PYDANTIC.dump_python(moment, mode="json")
    assert json_datetime(moment) == pydantic
    # a body holding the time as it is, written with the option, says the same
    assert orjson.loads(orjson.dumps({"t": moment}, option=JSON_TIMES)) == {"t": pydantic}


def test_utc_is_z_and_microseconds_only_when_there_are_some():
    assert json_datetime(datetime(2026, 1, 5, tzinfo=UTC)) == "2026-01-05T00:00:00Z"
    assert json_datetime(datetime(2026, 1, 5, 0, 0, 0, 1500, tzinfo=UTC)) == (
        "2026-01-05T00:00:00.001500Z"
    )
