"""tuspy, the tus project's Python client, against a real server: interrupt and resume."""

import hashlib
import io

import httpx
import pytest
import trimesh
from tusclient import client as tus

pytestmark = pytest.mark.e2e


def test_tuspy_uploads_a_mesh_in_32_byte_chunks_and_resumes(server):
    mesh = trimesh.creation.icosphere(subdivisions=1).export(file_type="glb")
    endpoint = f"{server}/api/v1/nodes/lab-store/uploads"
    metadata = {"filename": "sphere.glb", "index": "12"}
    # streams we own: tuspy leaves files it opened itself unclosed
    first = tus.TusClient(endpoint, headers=server.headers).uploader(
        file_stream=io.BytesIO(mesh), chunk_size=32, metadata=metadata, upload_checksum=True
    )
    first.upload(stop_at=320)  # interrupted after ten chunks
    assert first.offset == 320
    resumed = tus.TusClient(endpoint, headers=server.headers).uploader(
        file_stream=io.BytesIO(mesh), chunk_size=32, url=first.url, upload_checksum=True
    )
    assert resumed.get_offset() == 320  # it asks the server where to go on
    resumed.upload()
    stored = httpx.get(f"{server}/api/v1/nodes/lab-store/files/12")
    assert stored.headers["content-type"] == "model/gltf-binary"
    assert hashlib.sha256(stored.content).hexdigest() == hashlib.sha256(mesh).hexdigest()
