"""Rate limits counted by cost, per process and shared through PostgreSQL."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import httpx
import pytest
from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.requests import Request
from starlette.responses import PlainTextResponse
from starlette.routing import Route

from api.auth import Authenticate
from api.rate import MAX_COST, RateLimiter, SharedRate, extra_cost
from storage.config import Settings
from storage.db import Database
from tests.conftest import fresh_database_url

pytestmark = pytest.mark.anyio


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


@pytest.mark.parametrize(
    ("state", "extra"),
    [
        (None, 0.0),
        ({}, 0.0),
        ({"cost": 0.5}, 0.0),
        ({"cost": 1}, 0.0),
        ({"cost": 3}, 2.0),
        ({"cost": 2.5}, 1.5),
        ({"cost": math.nan}, 0.0),
        ({"cost": math.inf}, MAX_COST - 1),
        ({"cost": True}, 0.0),
        ({"cost": "9"}, 0.0),
    ],
)
def test_what_a_request_costs_past_its_admission(state, extra):
    assert extra_cost(state) == extra


def test_a_costly_request_is_paid_off_before_the_next_goes():
    clock = Clock()
    limiter = RateLimiter(1.0, 5, clock=clock)
    assert limiter.take("k") == 0
    limiter.charge("k", 9.0)  # ten requests' worth: five more than the bucket held
    assert limiter.take("k") == 6  # -5 now: six seconds until one is whole again
    clock.now += 5.9
    assert limiter.take("k") == 1
    clock.now += 0.2
    assert limiter.take("k") == 0
    assert limiter.take("other") == 0  # another caller's bucket is its own


def test_without_a_cost_the_bucket_counts_requests():
    clock = Clock()
    limiter = RateLimiter(1.0, 5, clock=clock)
    assert [limiter.take("k") for _ in range(6)] == [0, 0, 0, 0, 0, 1]
    limiter.charge("k", 0.0)
    clock.now += 1.0
    assert limiter.take("k") == 0


def _costly_app(cost: float | None, **settings: Any) -> Starlette:
    async def work(request: Request) -> PlainTextResponse:
        if cost is not None:
            request.state.cost = cost  # what an expensive route says after its work
        return PlainTextResponse("done")

    app = Starlette(
        routes=[Route("/api/work", work)],
        middleware=[Middleware(Authenticate, prefix="/api", reads_need_token=False, limiter=None)],
    )
    app.state.settings = Settings(database_url="sqlite://", **settings)
    return app


async def _admitted(app: Starlette, n: int) -> list[int]:
    transport = httpx.ASGITransport(app=app, client=("10.1.2.3", 1))
    async with httpx.AsyncClient(transport=transport, base_url="http://lom.test") as c:
        return [(await c.get("/api/work")).status_code for _ in range(n)]


async def test_authenticate_debits_what_the_route_said_it_cost():
    slow = {"anonymous_rate_per_s": 0.001, "anonymous_rate_burst": 10}
    assert await _admitted(_costly_app(None, **slow), 11) == [200] * 10 + [429]
    # each costs eight: 10 - 8 leaves 2, enough to admit one more, which leaves -6
    assert await _admitted(_costly_app(8.0, **slow), 4) == [200, 200, 429, 429]


@pytest.fixture
def postgres(tmp_path):
    with fresh_database_url("postgresql", tmp_path) as url:
        database = Database.open(Settings(database_url=url))
        yield database
        database.dispose()


async def test_two_processes_spend_one_bucket_on_postgresql(postgres):
    one = SharedRate(postgres, 0.001, 10, sync_s=0.05)
    two = SharedRate(postgres, 0.001, 10, sync_s=0.05)
    try:
        waits = []
        for i in range(12):
            waits.append(await (one if i % 2 else two).take_async("k"))
        assert waits.count(0) == 10  # the burst once, not once a process
        assert all(w > 0 for w in waits[10:])
    finally:
        await one.aclose()
        await two.aclose()


async def test_a_cost_told_in_one_process_is_owed_in_the_other(postgres):
    one = SharedRate(postgres, 0.001, 10, sync_s=0.05)
    two = SharedRate(postgres, 0.001, 10, sync_s=0.05)
    try:
        assert await one.take_async("k") == 0
        await one.charge_async("k", 7.0)  # eight in all
        await asyncio.sleep(0.3)  # one settles its debt with the database
        admitted = [await two.take_async("k") for _ in range(4)]
        assert admitted.count(0) == 2, admitted
    finally:
        await one.aclose()
        await two.aclose()
