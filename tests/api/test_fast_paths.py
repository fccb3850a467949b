"""The fast paths answer exactly as the FastAPI routes they stand in front of.

Here both apps read through the test's own transaction (the storage classes
that work on any database); test_fast_paths_on_sqlite.py runs the same tests
over a SQLite file with the classes that use the event loop's connections.
"""

import json
import secrets
from collections.abc import AsyncIterator, Callable
from contextlib import AsyncExitStack
from typing import Any

import httpx
import pytest

from api import fast_paths
from api.deps import services_of
from api.main import create_app
from api.prefix import API_PREFIX
from lom import access
from lom.access import Scope
from tests.conftest import api_client, make_token
from tests.factories import create

pytestmark = pytest.mark.anyio
OCTETS = {"content-type": "application/octet-stream"}
COMPARED = (
    "content-type",
    "etag",
    "content-range",
    "accept-ranges",
    "cache-control",
    "content-disposition",
    "content-security-policy",
    "x-content-type-options",
)
DATA = bytes(range(256)) * 4 + b"tail"  # 1,028 bytes: ranges and slices cross 64-byte chunks


@pytest.fixture
def apps(app: Any, database: Any, database_url: str) -> tuple[Any, Any]:
    """The app with its fast paths, and one without them over the same state."""
    plain = create_app(services=services_of(app), fast_paths=False)
    return app, plain


@pytest.fixture
async def clients(apps: tuple[Any, Any], admin_token: str) -> AsyncIterator[Any]:
    fast, slow = (api_client(one, admin_token) for one in apps)
    async with fast, slow:
        yield fast, slow


@pytest.fixture
def mint(database: Any) -> Callable[[str, list[Scope]], str]:
    """Makes a token both apps know: ``mint(name, scopes)``."""
    return lambda name, scopes: make_token(database, name, scopes)


async def same(
    fast, slow, method: str, url: str, content: bytes | None = None, **headers: str
) -> httpx.Response:
    one = await fast.request(method, url, headers=headers, content=content)
    two = await slow.request(method, url, headers=headers, content=content)
    assert one.status_code == two.status_code, (url, one.text, two.text)
    for header in COMPARED:
        mine, theirs = one.headers.get(header), two.headers.get(header)
        if one.headers.get("content-type", "").startswith("multipart/"):
            # each answer draws its own boundary: compare the bodies without it
            mine, theirs = _unbound(one, mine), _unbound(two, theirs)
        assert mine == theirs, (url, header)
    if one.status_code < 300:
        assert _unbound(one, one.content) == _unbound(two, two.content)
    elif one.status_code >= 400 and method != "HEAD":
        assert one.json() == two.json(), url  # the whole problem: detail, fields, extras
    return one


def _unbound(response: httpx.Response, value: Any) -> Any:
    media = response.headers.get("content-type", "")
    if value is None or "boundary=" not in media:
        return value
    boundary = media.split("boundary=")[1]
    return value.replace(boundary if isinstance(value, str) else boundary.encode(), type(value)())


async def test_documents(clients):
    fast, slow = clients
    a = await create(fast, edges=[])
    for url in (f"/nodes/{a['id']}", f"/nodes/{a['id']}/lom", "/nodes/nobody", "/nodes/BAD"):
        await same(fast, slow, "GET", url)
    tag = (await fast.get(f"/nodes/{a['id']}")).headers["etag"]
    assert (
        await same(fast, slow, "GET", f"/nodes/{a['id']}/lom", **{"if-none-match": tag})
    ).status_code == 304


@pytest.mark.parametrize(
    ("method", "suffix", "headers"),
    [
        ("GET", "/2", {}),
        ("HEAD", "/2", {}),
        ("GET", "/2", {"range": "bytes=60-200"}),
        ("HEAD", "/2", {"range": "bytes=0-9"}),
        ("GET", "/2", {"range": "bytes=-5"}),
        ("GET", "/2", {"range": "bytes=0-1,500-600"}),
        ("GET", "/2", {"range": "bytes=5000-"}),
        ("GET", "/2", {"range": "bytes=0-9", "if-range": '"stale"'}),
        ("GET", "/0", {"range": "bytes=0-9"}),
        ("GET", "/1", {}),
        ("GET", "/7", {}),
        ("GET", "/99999", {}),
        ("GET", "/x", {}),
        ("GET", "/-1", {}),
    ],
)
async def test_downloads(clients, method, suffix, headers):
    fast, slow = clients
    a = await create(fast)
    put = await fast.put(
        f"/nodes/{a['id']}/files/2", params={"name": "d.bin"}, content=DATA, headers=OCTETS
    )
    assert put.status_code == 200
    await same(fast, slow, method, f"/nodes/{a['id']}/files{suffix}", **headers)
    await same(fast, slow, method, f"/nodes/nobody/files{suffix}", **headers)


@pytest.mark.parametrize(
    ("name", "media", "shown"),
    [
        ("x.html", "text/html", False),
        ("x.svg", "image/svg+xml", False),
        ("x.xml", "application/xml", False),
        ("x.js", "text/javascript", False),
        ("x.txt", "TEXT/HTML", False),  # the declared type decides, whatever its case
        ("über.xhtml", "application/xhtml+xml", False),
        ("x.png", "image/png", True),
        ("x.html", "application/octet-stream", True),  # a browser only downloads that
    ],
)
@pytest.mark.parametrize(
    ("method", "headers"),
    [
        ("GET", {}),
        ("HEAD", {}),
        ("GET", {"range": "bytes=0-3"}),
        ("GET", {"range": "bytes=0-1,5-6"}),
    ],
)
async def test_files_a_browser_would_render_are_attachments(
    clients, name, media, shown, method, headers
):
    fast, slow = clients
    a = await create(fast)
    page = b"<html><script>alert(document.cookie)</script></html>"
    put = await fast.put(
        f"/nodes/{a['id']}/files/2",
        params={"name": name},
        content=page,
        headers={"content-type": media},
    )
    assert put.status_code == 200, put.text
    got = await same(fast, slow, method, f"/nodes/{a['id']}/files/2", **headers)
    assert got.status_code in (200, 206)
    disposition = got.headers["content-disposition"]
    assert disposition.startswith("inline;" if shown else "attachment;"), disposition
    assert got.headers["x-content-type-options"] == "nosniff"
    assert "sandbox" in got.headers["content-security-policy"]
    assert "default-src 'none'" in got.headers["content-security-policy"]


async def _sending(client) -> tuple[dict[str, Any], str]:
    """A node holding DATA as file 2, and the path of a send session open on it."""
    a = await create(client)
    await client.put(
        f"/nodes/{a['id']}/files/2", params={"name": "d.bin"}, content=DATA, headers=OCTETS
    )
    opened = await client.post(
        f"/nodes/{a['id']}/files/2/sessions", json={"request": "open_to_send"}
    )
    return a, opened.headers["location"].removeprefix("/api/v1")


async def test_slices(clients):
    fast, slow = clients
    a, url = await _sending(fast)
    for n in (0, 1, 5, 6, 33, 2**31, "x"):
        await same(fast, slow, "GET", f"{url}/slices/{n}")
    for window in range(5):
        await fast.post(f"{url}/ack", json={"window": window, "next_packet": 6})
    last = await same(fast, slow, "GET", f"{url}/slices/32")
    assert (last.content, last.headers["slice-final"]) == (DATA[1024:], "?1")
    wrong = url.replace("/files/2/", "/files/3/")
    for other in (wrong, url[:-1] + "0", url.replace(a["id"], "nobody"), url[:-1]):
        await same(fast, slow, "GET", f"{other}/slices/30")
    receive = await fast.post(
        f"/nodes/{a['id']}/files/4/sessions", json={"request": "open_to_receive", "name": "w.bin"}
    )
    await same(fast, slow, "GET", receive.headers["location"].removeprefix("/api/v1") + "/slices/0")


JSON = {"content-type": "application/json"}


@pytest.mark.parametrize(
    ("body", "headers"),
    [
        (b'{"window": 1, "next_packet": 6}', JSON),  # not the current window
        (b'{"window": 0, "next_packet": 7}', JSON),  # more than the window holds
        (b'{"window": 0, "next_packet": 2}', JSON),  # a resend: the window stays
        (b'{"window": 0, "next_packet": 2}', {"content-type": "application/json; charset=utf-8"}),
        (b'{"window": 0}', JSON),
        (b'{"window": 0, "next_packet": 6, "more": 1}', JSON),
        (b'{"window": -1, "next_packet": 6}', JSON),
        (b"{not json", JSON),
        (b'{"window": 0, "next_packet": 6}', {"content-type": "text/plain"}),
        (b'{"window": 0, "next_packet": 2' + b" " * 2000 + b"}", JSON),
    ],
)
async def test_acknowledgements_that_change_nothing(clients, snapshot, body, headers):
    fast, slow = clients
    _, url = await _sending(fast)
    before = snapshot()
    await same(fast, slow, "POST", f"{url}/ack", body, **headers)
    assert snapshot() == before


async def test_acknowledgements_move_the_window(clients):
    fast, slow = clients
    a = await create(fast)
    await fast.put(
        f"/nodes/{a['id']}/files/2", params={"name": "d.bin"}, content=DATA, headers=OCTETS
    )
    urls = []
    for _ in range(2):
        opened = await fast.post(
            f"/nodes/{a['id']}/files/2/sessions", json={"request": "open_to_send"}
        )
        urls.append(opened.headers["location"].removeprefix("/api/v1"))
    for window in range(3):
        body = b'{"window": %d, "next_packet": 6}' % window
        one = await fast.post(f"{urls[0]}/ack", content=body, headers=JSON)
        two = await slow.post(f"{urls[1]}/ack", content=body, headers=JSON)
        assert one.status_code == two.status_code == 200
        mine, theirs = one.json(), two.json()
        for varying in ("session", "expires_at"):
            del mine[varying], theirs[varying]
        assert mine == theirs
        assert mine["window"] == window + 1
    for url in urls + [url.replace(a["id"], "nobody") for url in urls]:
        await same(fast, slow, "POST", f"{url}/ack", b'{"window": 9, "next_packet": 6}', **JSON)


async def test_slices_and_acks_answer_only_the_sessions_opener(apps, clients, mint, snapshot):
    """Anyone else gets a missing session's 404 on both paths, and changes nothing."""
    admin, _ = clients
    a = await create(admin)
    await admin.put(
        f"/nodes/{a['id']}/files/2", params={"name": "d.bin"}, content=DATA, headers=OCTETS
    )
    tokens = {
        "a reader": mint("a reader", [Scope.read]),
        "another reader": mint("another reader", [Scope.read]),
        "a writer": mint("a writer", [Scope.write]),
        "an admin": mint("an admin", [Scope.admin]),
        "anonymous": None,
    }
    ack = b'{"window": 0, "next_packet": 6}'
    async with AsyncExitStack() as stack:
        pairs = {
            who: [await stack.enter_async_context(api_client(one, token)) for one in apps]
            for who, token in tokens.items()
        }
        for opener in ("a reader", "anonymous"):
            opened = await pairs[opener][0].post(
                f"/nodes/{a['id']}/files/2/sessions", json={"request": "open_to_send"}
            )
            assert opened.status_code == 201, opened.text
            url = opened.headers["location"].removeprefix("/api/v1")
            sid = url.rsplit("/", 1)[1]
            before = snapshot()
            for who, (fast, slow) in pairs.items():
                if who == opener:
                    continue
                for method, leaf, body, headers in (
                    ("GET", "/slices/0", None, {}),
                    ("POST", "/ack", ack, JSON),
                ):
                    missing = secrets.token_hex(16)
                    real = await same(fast, slow, method, url + leaf, body, **headers)
                    absent = await same(
                        fast, slow, method, url.replace(sid, missing) + leaf, body, **headers
                    )
                    assert real.status_code == absent.status_code == 404, (opener, who)
                    assert real.json() == json.loads(absent.text.replace(missing, sid))
            assert snapshot() == before
            mine = pairs[opener][0]
            first = await mine.get(f"{url}/slices/0")
            assert (first.status_code, first.content) == (200, DATA[:32])
            moved = await mine.post(f"{url}/ack", content=ack, headers=JSON)
            assert (moved.status_code, moved.json()["window"]) == (200, 1)


@pytest.fixture
def elma(database, app):
    from sim_bridge.seed import seed

    with database.write() as s:
        seed(s, app.state.services.blobs)


SCENE_REQUESTS = [
    ("GET", "/robots/elma/scene.glb", {}),
    ("GET", "/robots/elma/scene.gltf", {}),
    ("GET", "/robots/elma/scene.stl", {}),
    ("GET", "/robots/elma/scene.glb?pose=neutral", {}),
    ("GET", "/robots/elma/scene.glb?pose=sideways", {}),
    ("GET", "/robots/elma/scene.glb?pose=current&pose=neutral", {}),
    ("GET", "/robots/elma/scene.glb?other=1", {}),
    ("GET", "/robots/elma/scene.fbx", {}),
    ("GET", "/robots/elma/nothing.glb", {}),
    ("GET", "/robots/nobody/scene.glb", {}),
    ("GET", "/robots/lab/scene.glb", {}),
    ("HEAD", "/robots/elma/scene.glb", {}),
    ("GET", "/robots/elma/scene.glb", {"range": "bytes=0-11"}),
]


async def test_scenes(clients, elma):
    fast, slow = clients
    for method, url, headers in SCENE_REQUESTS:
        await same(fast, slow, method, url, **headers)
    tag = (await fast.get("/robots/elma/scene.glb")).headers["etag"]
    cached = await same(fast, slow, "GET", "/robots/elma/scene.glb", **{"if-none-match": tag})
    assert cached.status_code == 304


@pytest.mark.parametrize("index", [0, 1, 9])
async def test_a_scene_whose_mesh_is_a_generated_or_missing_file(clients, elma, index):
    fast, slow = clients
    localisation = (await slow.get("/nodes/elma-leg-l1/lom/localisation")).json()
    for rep in localisation["representations"]:
        if rep["kind"] == "mesh":
            rep["uri"] = f"nodes/elma-leg-l1/files/{index}"
    put = await slow.put("/nodes/elma-leg-l1/lom/localisation", json=localisation)
    assert put.status_code == 200, put.text

    answer = await same(fast, slow, "GET", "/robots/elma/scene.glb")

    # files 0 and 1 exist but are the control model's JSON; file 9 is not there at all
    assert answer.status_code == (422 if index < 2 else 404)


FAST_OPERATIONS = [
    ("get", "/nodes/{node_id}"),
    ("get", "/nodes/{node_id}/lom"),
    ("get", "/nodes/{node_id}/files/{index}"),
    ("get", "/nodes/{node_id}/files/{index}/sessions/{sid}/slices/{n}"),
    ("post", "/nodes/{node_id}/files/{index}/sessions/{sid}/ack"),
    ("get", "/robots/{robot}/scene.{format}"),
]


def test_the_fast_paths_check_the_scope_of_the_routes_they_stand_in_for(app):
    paths = app.openapi()["paths"]
    for method, path in FAST_OPERATIONS:
        security = paths[API_PREFIX + path][method]["security"]
        assert security[0] == {"token": [fast_paths.ROUTES_SCOPE.value]}, (method, path)


async def test_a_token_without_read_is_refused_on_the_fast_paths_too(
    apps, clients, mint, monkeypatch
):
    """Every scope implies read today; one that did not must not read through a fast path."""
    monkeypatch.setitem(access.IMPLIED, Scope.sim, frozenset({Scope.sim}))
    admin, _ = clients
    a = await create(admin)
    token = mint("simulation only", [Scope.sim])
    async with api_client(apps[0], token) as fast, api_client(apps[1], token) as slow:
        for url in (f"/nodes/{a['id']}", f"/nodes/{a['id']}/lom", "/robots/elma/scene.glb"):
            refused = await same(fast, slow, "GET", url)
            assert refused.status_code == 403, (url, refused.text)
