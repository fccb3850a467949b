"""Posing a robot: the scene's validator names what the scene drew."""

import io

import pytest
import trimesh

from sim_bridge import posing
from sim_bridge.seed import seed
from storage import files, robots


@pytest.fixture
def store(session, app):
    seed(session, app.state.blobs)
    return robots.SessionStore(session, app.state.blobs)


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
