"""/viewer serves the built viewer; without a build it says how to make one."""

import httpx
import pytest

from api.viewer_app import viewer

pytestmark = pytest.mark.anyio


async def get(app, path):
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://lom.test") as c:
        return await c.get(path)


async def test_without_a_build_the_viewer_says_how_to_make_one(tmp_path):
    app = viewer(tmp_path / "later")
    r = await get(app, "/")
    assert r.status_code == 503
    assert r.headers["content-type"] == "application/problem+json"
    assert "make run" in r.json()["detail"]
    (tmp_path / "later").mkdir()
    (tmp_path / "later" / "index.html").write_text("<!doctype html><title>v</title>")
    assert (await get(app, "/")).status_code == 200  # built after start-up: served


async def test_a_build_is_served_and_nothing_outside_it(tmp_path, database, database_url):
    from api.main import create_app
    from storage.config import Settings

    build = tmp_path / "viewer"
    (build / "assets").mkdir(parents=True)
    (build / "index.html").write_text("<!doctype html><title>v</title>")
    (build / "assets" / "viewer.js").write_text("export {}")
    (tmp_path / "secret.txt").write_text("no")
    app = create_app(Settings(database_url=database_url, viewer_dir=build), database=database)
    assert (await get(app, "/viewer/")).text.startswith("<!doctype html>")
    r = await get(app, "/viewer/assets/viewer.js")
    assert r.status_code == 200
    assert "javascript" in r.headers["content-type"]
    for outside in (
        "/viewer/%2e%2e/secret.txt",
        "/viewer/..%2fsecret.txt",
        "/viewer/assets/nope.js",
    ):
        r = await get(app, outside)
        assert r.status_code == 404, outside
        assert r.headers["content-type"] == "application/problem+json"


async def test_the_app_redirects_to_the_viewer(client):
    r = await client.get("http://lom.test/viewer")
    assert r.status_code == 308
    assert r.headers["location"] == "/viewer/"
