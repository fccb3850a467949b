"""A transfer session or a tus upload answers only the caller that opened it.

Anyone else (another token, an admin, anonymous for a token's session, a
token for an anonymous one) gets exactly what an id that does not exist
gets, and changes nothing.  Every test runs twice: on the app whose fast
paths answer slices and acknowledgements ahead of the router, and on one
without them.
"""

from __future__ import annotations

import re
import secrets
from collections.abc import AsyncIterator
from contextlib import AsyncExitStack
from typing import Any

import httpx
import pytest
from sqlalchemy import update

from api.deps import services_of
from api.main import create_app
from lom.access import Scope
from storage import orm
from storage.types import utcnow
from tests.conftest import api_client, make_token
from tests.factories import create

pytestmark = pytest.mark.anyio
OCTETS = {"content-type": "application/octet-stream"}
TUS = {"Tus-Resumable": "1.0.0"}
CHUNK = {**TUS, "content-type": "application/offset+octet-stream"}
DATA = bytes((i * 29 + 5) % 256 for i in range(200))  # 7 slices of 32, the last short
OPENER = "opener"
STRANGERS = ("another writer", "an admin", "anonymous")
VARYING = frozenset({"x-request-id"})


@pytest.fixture(params=["fast paths", "routes only"])
def server(request: pytest.FixtureRequest, app: Any, database: Any, database_url: str) -> Any:
    """The test app, or one like it without ``api.fast_paths`` (over the same state)."""
    if request.param == "fast paths":
        return app
    plain = create_app(services=services_of(app), fast_paths=False)
    return plain


@pytest.fixture
async def callers(server: Any, database: Any) -> AsyncIterator[dict[str, httpx.AsyncClient]]:
    """A client for the opener (a write token), for each stranger, and for a reader."""
    tokens = {
        OPENER: make_token(database, OPENER, [Scope.write]),
        "another writer": make_token(database, "another writer", [Scope.write]),
        "an admin": make_token(database, "an admin", [Scope.admin]),
        "a reader": make_token(database, "a reader", [Scope.read]),
        "anonymous": None,
    }
    async with AsyncExitStack() as stack:
        yield {
            who: await stack.enter_async_context(api_client(server, token))
            for who, token in tokens.items()
        }


def _headers(response: httpx.Response) -> dict[str, str]:
    return {k: v for k, v in response.headers.items() if k not in VARYING}


async def refused_as_missing(
    client: httpx.AsyncClient, method: str, url: str, sid: str, **kw: Any
) -> httpx.Response:
    """``client``'s answer at ``url``, asserted the same as at an id that does not exist."""
    missing = secrets.token_hex(16)
    real = await client.request(method, url, **kw)
    absent = await client.request(method, url.replace(sid, missing), **kw)
    assert real.status_code == absent.status_code, (method, url, real.text, absent.text)
    assert _headers(real) == _headers(absent), (method, url)
    assert real.content == absent.content.replace(missing.encode(), sid.encode()), (method, url)
    return real


def _expect(response: httpx.Response, who: str, needs_write: bool, what: str) -> None:
    """404 as for a missing id; 401 for anonymous where the route needs a write token anyway."""
    if who == "anonymous" and needs_write:
        assert response.status_code == 401, response.text
        return
    assert response.status_code == 404, (who, response.text)
    if response.request.method != "HEAD":
        assert response.headers["content-type"] == "application/problem+json"
        assert response.json()["detail"].startswith(f"no {what} "), response.text


def _sid(response: httpx.Response) -> tuple[str, str]:
    """The URL (without the prefix) and the id a creation's Location names."""
    url = response.headers["location"].removeprefix("/api/v1")
    sid = url.rsplit("/", 1)[1]
    assert re.fullmatch(r"[0-9a-f]{32}", sid), sid  # 128 random bits
    return url, sid


async def _node_with_file(client: httpx.AsyncClient) -> str:
    node_id = str((await create(client))["id"])
    put = await client.put(
        f"/nodes/{node_id}/files/2", params={"name": "d.bin"}, content=DATA, headers=OCTETS
    )
    assert put.status_code == 200, put.text
    return node_id


async def test_a_send_session_answers_only_its_opener(callers, snapshot):
    me = callers[OPENER]
    node_id = await _node_with_file(me)
    opened = await me.post(
        f"/nodes/{node_id}/files/2/sessions", json={"request": "open_to_send_ra", "window": 2}
    )
    assert opened.status_code == 201, opened.text
    url, sid = _sid(opened)
    moved = await me.put(f"{url}/position", json={"rw_ptr": 64, "rw_length": 100})
    assert moved.status_code == 200, moved.text
    before = snapshot()
    operations = [
        ("GET", url, {}, False),
        ("PUT", f"{url}/position", {"json": {"rw_ptr": 0, "rw_length": 10}}, False),
        ("GET", f"{url}/slices/0", {}, False),
        ("POST", f"{url}/ack", {"json": {"window": 0, "next_packet": 2}}, False),
        ("DELETE", url, {}, False),
        ("DELETE", url, {"params": {"discard": "true"}}, False),
    ]
    for who in (*STRANGERS, "a reader"):
        for method, target, kw, needs_write in operations:
            answer = await refused_as_missing(callers[who], method, target, sid, **kw)
            _expect(answer, who, needs_write, "transfer session")
    assert snapshot() == before
    # the opener's session is as it left it: reading goes on from rw_ptr 64
    got = b""
    for n in range(4):
        piece = await me.get(f"{url}/slices/{n}")
        assert piece.status_code == 200, piece.text
        got += piece.content
        if n % 2 == 1 or piece.headers.get("slice-final") == "?1":
            ack = await me.post(f"{url}/ack", json={"window": n // 2, "next_packet": 2})
            assert ack.status_code == 200, ack.text
    assert got == DATA[64:164]
    assert (await me.get(url)).json()["window"] == 2
    assert (await me.delete(url)).json()["status"] == "FS_XFER_OK"


async def test_a_receive_session_is_written_and_closed_by_its_opener_alone(callers, snapshot):
    me = callers[OPENER]
    node_id = str((await create(me))["id"])
    opened = await me.post(
        f"/nodes/{node_id}/files/4/sessions",
        json={"request": "open_to_receive", "name": "mine.bin", "window": 2},
    )
    url, sid = _sid(opened)
    first = await me.put(f"{url}/slices/0", content=DATA[:32], headers=OCTETS)
    assert first.status_code == 200, first.text
    before = snapshot()
    operations = [
        ("GET", url, {}, False),
        ("PUT", f"{url}/slices/1", {"content": b"theirs", "headers": OCTETS}, True),
        ("POST", f"{url}/ack", {"json": {"window": 0, "next_packet": 2}}, False),
        ("DELETE", url, {}, False),  # would publish the file
        ("DELETE", url, {"params": {"discard": "true"}}, False),  # would drop the written slice
    ]
    for who in STRANGERS:
        for method, target, kw, needs_write in operations:
            answer = await refused_as_missing(callers[who], method, target, sid, **kw)
            _expect(answer, who, needs_write, "transfer session")
    assert snapshot() == before
    assert (await me.get(f"/nodes/{node_id}/files/4")).status_code == 404  # nothing published
    rest = await me.put(f"{url}/slices/1", content=b"end", headers=OCTETS)
    assert rest.status_code == 200, rest.text
    closed = await me.delete(url)
    assert closed.json()["status"] == "FS_XFER_OK", closed.text
    assert (await me.get(f"/nodes/{node_id}/files/4")).content == DATA[:32] + b"end"


async def test_an_anonymous_read_session_is_anonymous_callers_alone(callers, snapshot):
    node_id = await _node_with_file(callers[OPENER])
    anonymous = callers["anonymous"]
    opened = await anonymous.post(
        f"/nodes/{node_id}/files/2/sessions", json={"request": "open_to_send", "window": 8}
    )
    assert opened.status_code == 201, opened.text
    url, sid = _sid(opened)
    before = snapshot()
    operations = [
        ("GET", url, {}),
        ("GET", f"{url}/slices/0", {}),
        ("POST", f"{url}/ack", {"json": {"window": 0, "next_packet": 8}}),
        ("DELETE", url, {}),
    ]
    for who in (OPENER, "an admin", "a reader"):
        for method, target, kw in operations:
            answer = await refused_as_missing(callers[who], method, target, sid, **kw)
            _expect(answer, who, False, "transfer session")
    assert snapshot() == before
    got = b""
    for n in range(7):
        piece = await anonymous.get(f"{url}/slices/{n}")
        assert piece.status_code == 200, piece.text
        got += piece.content
    assert got == DATA
    ack = await anonymous.post(f"{url}/ack", json={"window": 0, "next_packet": 8})
    assert ack.status_code == 200, ack.text
    assert (await anonymous.delete(url)).json()["status"] == "FS_XFER_OK"


async def test_a_stranger_learns_nothing_from_a_timed_out_session(callers, database):
    node_id = await _node_with_file(callers[OPENER])
    opened = await callers[OPENER].post(
        f"/nodes/{node_id}/files/2/sessions", json={"request": "open_to_send"}
    )
    url, sid = _sid(opened)
    with database.write() as s:
        s.execute(
            update(orm.TransferSession)
            .where(orm.TransferSession.id == sid)
            .values(expires_at=utcnow().replace(year=2000))
        )
    for target in (url, f"{url}/slices/0"):
        assert (await callers[OPENER].get(target)).status_code == 410
        for who in STRANGERS:
            answer = await refused_as_missing(callers[who], "GET", target, sid)
            _expect(answer, who, False, "transfer session")


async def test_a_tus_upload_answers_only_its_creator(callers, snapshot):
    me = callers[OPENER]
    node_id = str((await create(me))["id"])
    created = await me.post(
        f"/nodes/{node_id}/uploads",
        headers={
            **TUS,
            "Upload-Length": str(len(DATA)),
            "Upload-Metadata": "filename bWluZS5iaW4=,index Ng==",  # mine.bin, 6
        },
    )
    assert created.status_code == 201, created.text
    url, uid = _sid(created)
    first = await me.patch(url, content=DATA[:50], headers={**CHUNK, "Upload-Offset": "0"})
    assert first.status_code == 204, first.text
    before = snapshot()
    operations = [
        ("HEAD", url, {"headers": TUS}, False),
        ("PATCH", url, {"content": DATA[50:], "headers": {**CHUNK, "Upload-Offset": "50"}}, True),
        ("DELETE", url, {"headers": TUS}, True),
    ]
    for who in STRANGERS:
        for method, target, kw, needs_write in operations:
            answer = await refused_as_missing(callers[who], method, target, uid, **kw)
            _expect(answer, who, needs_write, "upload")
            assert answer.headers["tus-resumable"] == "1.0.0"
    assert snapshot() == before
    head = await me.head(url, headers=TUS)
    assert (head.status_code, head.headers["upload-offset"]) == (200, "50")
    rest = await me.patch(url, content=DATA[50:], headers={**CHUNK, "Upload-Offset": "50"})
    assert rest.status_code == 204, rest.text
    assert (await me.get(f"/nodes/{node_id}/files/6")).content == DATA
    # finished, the record is still its creator's alone
    for who in STRANGERS[:2]:
        answer = await refused_as_missing(callers[who], "DELETE", url, uid, headers=TUS)
        _expect(answer, who, True, "upload")
    assert (await me.delete(url, headers=TUS)).status_code == 204


async def test_a_stranger_learns_nothing_from_an_expired_upload(callers, database):
    me = callers[OPENER]
    node_id = str((await create(me))["id"])
    created = await me.post(
        f"/nodes/{node_id}/uploads",
        headers={**TUS, "Upload-Length": "10", "Upload-Metadata": "filename eC5iaW4="},
    )
    url, uid = _sid(created)
    with database.write() as s:
        s.execute(update(orm.Upload).values(expires_at=utcnow().replace(year=2000)))
    assert (await me.head(url, headers=TUS)).status_code == 410
    for who in STRANGERS:
        answer = await refused_as_missing(callers[who], "HEAD", url, uid, headers=TUS)
        _expect(answer, who, False, "upload")
