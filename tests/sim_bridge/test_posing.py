"""Posing a robot: the scene's validator names what the scene drew."""

import io

import pytest
import trimesh

from sim_bridge import posing
from sim_bridge.seed import seed
from storage import files
from storage.runtime.loop import robots


@pytest.fixture
def store(session, app):
    seed(session, app.state.services.blobs)
    return robots.SessionStore(session, app.state.services.blobs)


def test_a_file_changed_after_the_versions_were_read_is_in_the_scenes_tag(store, session):
    stale_tag, stale = posing.scene_tag(store, "elma", "glb", "current")
    box = trimesh.creation.box(extents=(1, 1, 1)).export(file_type="glb")
    # on PostgreSQL the next statement may well see this: a writer committed in between
    files.put(
        session,
        store.blobs,
        "elma-leg-l1",
        2,
        name="leg.glb",
        media_type="model/gltf-binary",
        data=box,
    )

    posed = posing.scene(store, "elma", "glb", "current", stale)

    fresh_tag, _ = posing.scene_tag(store, "elma", "glb", "current")
    assert posed.etag == fresh_tag != stale_tag
    drawn = trimesh.load(io.BytesIO(posed.data), file_type="glb", force="scene")
    _, geometry = drawn.graph["elma-leg-l1"]
    assert drawn.geometry[geometry].extents == pytest.approx((1, 1, 1))  # the box was drawn


@pytest.fixture
def posed_cache_bytes(monkeypatch):
    """Set LOM_POSED_CACHE_BYTES for this test, the caches emptied before and after."""
    from storage.config import get_settings

    def set_to(limit: int) -> None:
        monkeypatch.setenv("LOM_POSED_CACHE_BYTES", str(limit))
        get_settings.cache_clear()
        for cache in (posing._meshes, posing._parts, posing._templates):
            cache.clear()

    yield set_to
    monkeypatch.delenv("LOM_POSED_CACHE_BYTES")
    get_settings.cache_clear()
    for cache in (posing._meshes, posing._parts, posing._templates):
        cache.clear()


def _big_leg(store, session, subdivisions=5):
    """A leg mesh of ~20,000 triangles: about 0.7 MB of arrays once read."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.05)
    files.put(
        session,
        store.blobs,
        "elma-leg-l1",
        2,
        name="leg.glb",
        media_type="model/gltf-binary",
        data=sphere.export(file_type="glb"),
    )
    return sphere


def test_the_posed_caches_keep_to_their_bytes(store, session, posed_cache_bytes):
    sphere = _big_leg(store, session)
    arrays = sphere.vertices.nbytes + sphere.faces.nbytes
    posed_cache_bytes(64 << 20)
    posing.scene(store, "elma", "glb", "current")
    roomy = posing.cached_bytes()
    assert roomy > 2 * arrays  # the read mesh and the packed scene, each weighed

    budget = arrays // 2  # smaller than the big leg: it is drawn but never kept
    posed_cache_bytes(budget)
    for mode in ("current", "neutral", "current"):
        posed = posing.scene(store, "elma", "glb", mode)
        assert posing.cached_bytes() <= budget
    drawn = trimesh.load(io.BytesIO(posed.data), file_type="glb", force="scene")
    _, geometry = drawn.graph["elma-leg-l1"]
    assert len(drawn.geometry[geometry].faces) == len(sphere.faces)


def test_a_budget_for_one_big_mesh_keeps_it_and_drops_the_rest(store, session, posed_cache_bytes):
    posed_cache_bytes(64 << 20)
    posing.node_mesh(store, "elma-leg-l1", "glb", "current", {})
    small = posing.cached_bytes()
    assert small > 0
    sphere = _big_leg(store, session, subdivisions=4)
    arrays = sphere.vertices.nbytes + sphere.faces.nbytes
    # room for the big leg's mesh and its template, not for what came before as well
    posed_cache_bytes(3 * arrays)
    posing.node_mesh(store, "elma-leg-l1", "glb", "current", {})
    posing.node_mesh(store, "elma-leg-l1", "glb", "neutral", {})
    assert 2 * arrays <= posing.cached_bytes() <= 3 * arrays
