"""A mesh's work is counted from its structure and refused over the limits, before loading."""

from __future__ import annotations

import io
import json

import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lom.errors import Invalid, LimitExceeded
from models3d import cost, structure
from models3d.cost import MeshLimits
from models3d.validate import inspect_mesh
from tests.models3d import hostile


def refused(data: bytes, file_type: str, limits: MeshLimits | None = None) -> Invalid:
    with pytest.raises(Invalid) as caught:
        inspect_mesh(data, file_type, limits)
    return caught.value


def test_one_mesh_drawn_by_many_nodes_counts_every_instance():
    data = hostile.fan_out(500, size=100)
    assert len(data) < 64_000
    assert cost.measure(data, "glb").triangles == 50_000
    error = refused(data, "glb", MeshLimits(triangles=10_000))
    assert isinstance(error, LimitExceeded)
    assert "50000 triangles" in error.message
    assert "LOM_MESH_MAX_TRIANGLES" in error.message
    assert error.extra == {
        "setting": "LOM_MESH_MAX_TRIANGLES",
        "limit": 10_000,
        "measured": 50_000,
    }
    # within the limit it loads, and the loader's count is the one computed
    assert inspect_mesh(data, "glb", MeshLimits(triangles=50_000)).faces == 50_000


def test_a_fan_out_through_shared_children_is_counted_without_walking_every_path():
    # each level's node lists the one below twice: 2^60 paths, 61 nodes
    built = hostile.Builder()
    below = built.node(built.mesh([1]))
    for _ in range(60):
        below = built.node(children=[below, below])
    built.root(below)
    error = refused(built.glb(), "glb")
    assert "triangles" in error.message
    assert "about 10^18" in error.message


def test_a_deep_node_chain_is_refused_by_its_depth():
    data = hostile.chain(5_000)
    assert cost.measure(data, "glb").depth == 5_000
    error = refused(data, "glb")
    assert "5000 levels of nested nodes" in error.message
    assert error.extra["setting"] == "LOM_MESH_MAX_DEPTH"


def test_a_node_cycle_is_refused():
    built = hostile.Builder()
    a = built.node(built.mesh([1]))
    b = built.node(children=[a])
    built.document["nodes"][a]["children"] = [b]
    built.root(b)
    assert "circle" in refused(built.glb(), "glb").message


def test_nodes_over_their_limit_are_refused_before_they_are_walked():
    built = hostile.Builder()
    mesh = built.mesh([1])
    for _ in range(200):
        built.node(mesh)
    built.root(0)
    error = refused(built.glb(), "glb", MeshLimits(nodes=100))
    assert "200 nodes" in error.message
    assert "LOM_MESH_MAX_NODES" in error.message


def test_primitives_count_after_instancing():
    built = hostile.Builder()
    mesh = built.mesh([1] * 20)
    for _ in range(10):
        built.root(built.node(mesh))
    assert cost.measure(built.glb(), "glb").primitives == 200
    assert (
        "LOM_MESH_MAX_PRIMITIVES" in refused(built.glb(), "glb", MeshLimits(primitives=100)).message
    )


def test_a_texture_of_100_megapixels_is_refused_from_its_header():
    data = hostile.textured(hostile.png_header(10_000, 10_000))
    assert len(data) < 2_000
    assert cost.measure(data, "glb").texture_pixels == 100_000_000
    error = refused(data, "glb")
    assert "100000000 texture pixels" in error.message
    assert error.extra["setting"] == "LOM_MESH_MAX_TEXTURE_PIXELS"


def test_image_sizes_come_from_png_jpeg_and_webp_headers():
    assert cost.image_size(hostile.png_header(640, 480)) == (640, 480)
    jpeg = (
        b"\xff\xd8"
        + b"\xff\xe0\x00\x10JFIF\x00\x01\x01\x00\x00\x01\x00\x01\x00\x00"
        + b"\xff\xc0\x00\x11\x08\x01\xe0\x02\x80\x03"
        + b"\x00" * 9
    )
    assert cost.image_size(jpeg) == (640, 480)
    webp = b"RIFF\x00\x00\x00\x00WEBPVP8X" + b"\x0a\x00\x00\x00" + b"\x00" * 4
    webp += (639).to_bytes(3, "little") + (479).to_bytes(3, "little")
    assert cost.image_size(webp) == (640, 480)
    assert cost.image_size(b"GIF89a...") is None


def test_an_image_whose_size_cannot_be_read_is_refused():
    assert "PNG, JPEG or WebP" in refused(hostile.textured(b"GIF89a" + b"\0" * 20), "glb").message


def test_a_real_texture_loads():
    import PIL.Image

    image = io.BytesIO()
    PIL.Image.new("RGB", (64, 32)).save(image, format="PNG")
    data = hostile.textured(image.getvalue())
    assert cost.measure(data, "glb").texture_pixels == 64 * 32
    assert inspect_mesh(data, "glb").faces == 1


def test_an_obj_face_of_many_corners_is_refused():
    data = hostile.many_corners(5_000)
    measured = cost.measure(data, "obj")
    assert (measured.face_corners, measured.triangles) == (5_000, 4_998)
    error = refused(data, "obj")
    assert "5000 corners in one face" in error.message
    assert error.extra["setting"] == "LOM_MESH_MAX_FACE_CORNERS"
    # under a higher limit it loads, triangulated as counted
    assert inspect_mesh(data, "obj", MeshLimits(face_corners=5_000)).faces == 4_998


def test_obj_triangles_count_past_the_face_count():
    # few faces, each of many corners: the triangles they make are what is limited
    lines = [f"v {i} {i % 7} {i % 3}" for i in range(200)]
    lines += ["f " + " ".join(str(i + 1) for i in range(200))] * 100
    data = "\n".join(lines).encode()
    assert cost.measure(data, "obj").triangles == 19_800
    assert "19800 triangles" in refused(data, "obj", MeshLimits(triangles=10_000)).message


def test_stl_and_ply_triangles_come_from_their_headers():
    box = trimesh.creation.box()
    assert cost.measure(box.export(file_type="stl"), "stl").triangles == 12
    assert cost.measure(box.export(file_type="stl_ascii").encode(), "stl").triangles == 12
    assert cost.measure(box.export(file_type="ply"), "ply").triangles == 12
    error = refused(box.export(file_type="stl"), "stl", MeshLimits(triangles=11))
    assert "12 triangles" in error.message


@pytest.mark.parametrize("depth", [100, 100_000])
def test_json_nested_deeply_is_refused_without_parsing(depth):
    data = hostile.deep_json(depth)
    assert structure.json_depth(data) == depth + 1
    error = refused(data, "gltf")
    assert f"nests {depth + 1} levels deep" in error.message
    with pytest.raises(Invalid):
        structure.check(data, "gltf")  # in this process too: no RecursionError


def test_brackets_inside_strings_do_not_count_as_nesting():
    data = json.dumps({"asset": {"version": "2.0", "generator": "[[[[{{{{" * 1000}}).encode()
    assert structure.json_depth(data) == 2


def test_a_strided_view_is_read_as_strided():
    data = hostile.interleaved()
    facts = inspect_mesh(data, "glb")
    assert facts.faces == 2
    assert facts.bounds == ((0.0, 0.0, 0.0), (3.0, 1.0, 0.0))


def test_a_strided_view_lying_about_its_elements_is_refused():
    error = refused(hostile.interleaved(lie=True), "glb")
    assert "accessors[0] declares 9 elements" in error.message


def test_a_stride_smaller_than_its_element_is_refused():
    document, binary = structure.glb_document(hostile.interleaved())
    document["bufferViews"][0]["byteStride"] = 8
    assert "byteStride is 8" in refused(hostile.glb(document, binary or b""), "glb").message


# a family of generated glTFs: trees of nodes, meshes shared between them, primitives of
# assorted sizes; each is refused with a 422, or loads with the triangles counted

trees = st.integers(1, 25).flatmap(
    lambda n: st.tuples(
        st.lists(st.lists(st.integers(1, 40), min_size=1, max_size=3), min_size=1, max_size=4),
        st.lists(st.integers(-1, 10_000), min_size=n, max_size=n),  # parent, by position
        st.lists(st.integers(-1, 3), min_size=n, max_size=n),  # mesh, -1 for none
    )
)


def _family_member(meshes, parents, drawn, lie=None):
    built = hostile.Builder()
    for sizes in meshes:
        built.mesh(sizes)
    children: list[list[int]] = [[] for _ in parents]
    for i, parent in enumerate(parents):
        if i and parent >= 0:
            children[parent % i].append(i)  # only earlier nodes: a tree
    for i, mesh in enumerate(drawn):
        built.node(mesh % len(meshes) if mesh >= 0 else None, children[i])
    for i, parent in enumerate(parents):
        if i == 0 or parent < 0:
            built.root(i)
    if lie is not None:  # one accessor's count off by a little
        which, by = lie
        accessors = built.document["accessors"]
        accessor = accessors[which % len(accessors)]
        accessor["count"] = max(accessor["count"] + by, 0)
    return built.glb()


family = settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
small_limits = st.builds(
    MeshLimits,
    triangles=st.integers(1, 400),
    nodes=st.integers(1, 30),
    depth=st.integers(1, 12),
    primitives=st.integers(1, 40),
)


def _over(measured, limits):
    return [
        name
        for name in ("triangles", "nodes", "depth", "primitives")
        if getattr(measured, name) > getattr(limits, name)
    ]


@family
@given(tree=trees, limits=small_limits)
def test_generated_gltfs_are_refused_or_load_as_counted(tree, limits):
    data = _family_member(*tree)
    measured = cost.measure(data, "glb")
    loaded = trimesh.load(io.BytesIO(data), file_type="glb", process=False)
    assert measured.triangles == sum(len(g.faces) for g in loaded.dump())
    over = _over(measured, limits)
    if over:
        error = refused(data, "glb", limits)
        assert isinstance(error, LimitExceeded)
        assert error.extra["setting"] in {f"LOM_MESH_MAX_{name.upper()}" for name in over}
    elif measured.triangles == 0:
        assert "no faces" in refused(data, "glb", limits).message
    else:
        assert inspect_mesh(data, "glb", limits).faces == measured.triangles


@family
@given(tree=trees, lie=st.tuples(st.integers(0, 100), st.integers(-4, 6)))
def test_generated_gltfs_with_a_lying_accessor_are_refused_or_load_as_counted(tree, lie):
    data = _family_member(*tree, lie=lie)
    try:
        facts = inspect_mesh(data, "glb")
    except Invalid:
        return  # a 422: what is refused is the file's fault, whichever check saw it
    assert facts.faces == cost.measure(data, "glb").triangles
