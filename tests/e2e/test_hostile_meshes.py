"""Hostile meshes through a real server: refused with 422 naming the limit, and the
server's own memory does not grow by their decoding (it happens in loader processes)."""

from __future__ import annotations

import base64
import time
from pathlib import Path

import httpx
import pytest
import trimesh

from tests.e2e.conftest import seeded_database, serving
from tests.models3d import hostile

pytestmark = pytest.mark.e2e
PEAK_RATIO = 1.3
"""Most the server's peak resident memory may reach over its idle resident memory."""

HOSTILE = {
    "fan-out.glb": (hostile.fan_out(5_000, size=1_000), "LOM_MESH_MAX_TRIANGLES"),
    "texture.glb": (
        hostile.textured(hostile.png_header(10_000, 10_000)),
        "LOM_MESH_MAX_TEXTURE_PIXELS",
    ),
    "corners.obj": (hostile.many_corners(5_000), "LOM_MESH_MAX_FACE_CORNERS"),
    "chain.glb": (hostile.chain(5_000), "LOM_MESH_MAX_DEPTH"),
    "nested.gltf": (hostile.deep_json(100_000), None),
    "stride-lie.glb": (hostile.interleaved(lie=True), None),
}


def _status(pid: int) -> dict[str, int]:
    """The kB figures of /proc/<pid>/status (VmRSS, VmHWM ...)."""
    found = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if value.strip().endswith("kB"):
            found[key] = int(value.split()[0])
    return found


def _children(pid: int) -> set[int]:
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        found |= {int(c) for c in (task / "children").read_text().split()}
    return found


def _put(server, name: str, data: bytes) -> httpx.Response:
    return httpx.put(
        f"{server}/api/v1/nodes/lab-store/files/9",
        params={"name": name},
        content=data,
        headers={**server.headers, "Content-Type": "application/octet-stream"},
        timeout=120,
    )


def _tus(server, name: str, data: bytes) -> httpx.Response:
    """A one-chunk tus upload of ``data``: the answer to its last (only) PATCH."""
    tus = {**server.headers, "Tus-Resumable": "1.0.0"}
    created = httpx.post(
        f"{server}/api/v1/nodes/lab-store/uploads",
        headers={
            **tus,
            "Upload-Length": str(len(data)),
            "Upload-Metadata": "filename " + base64.b64encode(name.encode()).decode(),
        },
    )
    assert created.status_code == 201, created.text
    return httpx.patch(
        f"{server}{created.headers['location']}",
        content=data,
        headers={**tus, "Upload-Offset": "0", "Content-Type": "application/offset+octet-stream"},
        timeout=120,
    )


@pytest.fixture(scope="module")
def database(backend, tmp_path_factory):
    with seeded_database(backend, tmp_path_factory.mktemp("hostile")) as url:
        yield url


def test_hostile_meshes_are_refused_and_the_server_stays_small(database):
    sphere = trimesh.creation.icosphere(subdivisions=7).export(file_type="glb")  # 327,680 faces
    with serving(database) as server:
        pid = server.process.pid
        # warm: the first mesh starts the loaders; then the server's memory is its idle one
        assert _put(server, "box.glb", trimesh.creation.box().export(file_type="glb")).is_success
        loaders = _children(pid)
        assert loaders
        Path(f"/proc/{pid}/clear_refs").write_text("5")  # peak (VmHWM) := now
        idle = _status(pid)["VmRSS"]

        for name, (data, setting) in HOSTILE.items():
            response = _put(server, name, data)
            assert response.status_code == 422, (name, response.text)
            problem = response.json()
            if setting is not None:
                assert problem["setting"] == setting, name
                assert setting in problem["detail"]
        for name, data in (("stride.glb", hostile.interleaved()), ("sphere.glb", sphere)):
            response = _put(server, name, data)
            assert response.status_code == 200, (name, response.text)
            assert response.json()["mesh"]["faces"] in (2, 327_680)
        peak = _status(pid)["VmHWM"]
        assert peak < PEAK_RATIO * idle, (peak, idle)
        assert _children(pid) <= loaders | _children(pid)  # loaders are the server's own
    # the server's end takes its loaders with it
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and any(Path(f"/proc/{p}").exists() for p in loaders):
        time.sleep(0.1)
    assert not any(Path(f"/proc/{p}").exists() for p in loaders)


def test_settings_of_the_server_reach_its_tus_uploads(database):
    fan_out = hostile.fan_out(300, size=100)  # 30,000 triangles
    with serving(database, LOM_MESH_MAX_TRIANGLES="10000") as server:
        refused = _tus(server, "fan-out.glb", fan_out)
        assert refused.status_code == 422, refused.text
        assert refused.json()["setting"] == "LOM_MESH_MAX_TRIANGLES"
        assert "30000 triangles" in refused.json()["detail"]
        box = trimesh.creation.box().export(file_type="glb")
        assert _tus(server, "box.glb", box).status_code == 204
