"""What every route shares, walked from the OpenAPI document so that none is forgotten:
HEAD wherever GET, a 405 that names every method the path answers."""

from __future__ import annotations

from typing import Any

import anyio
import pytest

from tests.api.test_auth import operations, url
from tests.factories import create

pytestmark = pytest.mark.anyio
STREAMS = {"/events", "/sims/{run_id}/stream"}
"""GETs that stream for as long as the client stays: HEAD alone is asked of them."""
QUERIES = {"/events": {"node": "lab-office"}, "/routes": {"from": "lab-office", "to": "lab-office"}}


def gets(app: Any) -> list[str]:
    return sorted(path for method, path, _ in operations(app) if method == "get")


async def _file(client) -> None:
    stored = await client.put(
        "/nodes/lab-office/files/2",
        params={"name": "data.bin"},
        content=b"x" * 1000,
        headers={"content-type": "application/octet-stream"},
    )
    assert stored.status_code in (200, 201), stored.text


async def test_every_get_answers_head_with_its_status_and_headers_and_no_body(app, client):
    await create(client, id="lab-office", name="Office")
    await _file(client)
    answered = 0
    for path in gets(app):
        with anyio.fail_after(10):
            head = await client.head(url(path), params=QUERIES.get(path))
        assert head.content == b"", path
        if path in STREAMS:
            assert head.status_code in (200, 404), (path, head.status_code)
            continue
        get = await client.get(url(path), params=QUERIES.get(path))
        assert head.status_code == get.status_code, (path, get.text[:300])
        assert head.headers.get("content-type") == get.headers.get("content-type"), path
        answered += get.status_code == 200
    assert len(gets(app)) > 40
    assert answered > 20  # not only the 404s of made-up ids


async def test_head_of_a_file_is_its_length_without_its_bytes(client):
    await create(client, id="lab-office", name="Office")
    await _file(client)
    head = await client.head("/nodes/lab-office/files/2")
    assert head.status_code == 200
    assert head.headers["content-length"] == "1000"
    assert head.content == b""


async def test_head_of_the_event_stream_ends_at_once(client):
    await create(client, id="lab-office", name="Office")
    with anyio.fail_after(5):
        head = await client.head("/events", params={"node": "lab-office"})
    assert head.status_code == 200
    assert head.headers["content-type"].startswith("text/event-stream")


@pytest.mark.parametrize(
    ("method", "path", "allow"),
    [
        ("DELETE", "/sims", "GET, HEAD, POST"),
        ("PUT", "/health", "GET, HEAD"),
        ("POST", "/nodes/lab-office", "DELETE, GET, HEAD, PATCH, PUT"),
    ],
)
async def test_a_405_allows_every_method_of_the_path(client, method, path, allow):
    answer = await client.request(method, path)
    assert answer.status_code == 405
    assert answer.headers["allow"] == allow
    assert answer.headers["content-type"] == "application/problem+json"
