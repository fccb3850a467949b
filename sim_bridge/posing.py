"""Posed localisation models: a node's mesh, or a robot's scene, at its joints' angles.

A jointed node (an ELMA leg) is drawn at ``pose @ R_1(q_1) @ R_2(q_2) ...``
where the angles are ``current`` (the values of the joints' output network
variables), ``neutral``, or given.  A robot is a site whose nodes' poses
name each other as parents: its scene is a glTF node per member carrying that
member's transform (nothing baked), each drawing its own mesh file.  STL,
OBJ and PLY have no scene graph, so for them the transforms are baked into
the vertices.

Meshes are read once per content (sha256), in a loader process bounded like
an upload (:mod:`models3d.loader`), and packed into a scene template once per
robot shape; a request then only computes transforms and writes the JSON
around the cached buffers (bench/mesh.py measures it).  The caches together
keep at most ``LOM_POSED_CACHE_BYTES`` of arrays.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from functools import partial
from typing import Any, Final, Literal, TypeVar, get_args

import numpy as np
import orjson
import trimesh
from numpy.typing import NDArray

from lom.errors import Invalid, NotFound
from lom.files import MEDIA_TYPES, mesh_format, node_file_in
from lom.localisation import Joint, LocalisationModel
from lom.poses import PoseSample
from models3d import gltf, kinematics, validate
from models3d.cost import MeshLimits
from storage import files
from storage.config import get_settings
from storage.nodes import Document
from storage.runtime.loop import robots

Format = Literal["glb", "gltf", "stl", "obj", "ply"]
PoseMode = Literal["current", "neutral"]
FORMATS: Final = frozenset(get_args(Format))
MODES: Final = frozenset(get_args(PoseMode))
SCENE_FORMATS: Final = frozenset({"glb", "gltf"})
"""Formats that keep the scene graph; the others get the transforms baked in."""
Y_UP_TO_Z_UP: Final = validate.Y_UP_TO_Z_UP
"""``(4, 4) float``: a glTF file's +y up turned to the LOM's +z up."""
METRES_PER: Final = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048}
"""The units a mesh representation may declare, in metres."""
MESH_CACHE = 64
PART_CACHE = 256
TEMPLATE_CACHE = 32
ENTRY_BYTES: Final = 256
"""What an entry costs besides its arrays (the dict slot, the key, small objects)."""

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


def weight(value: object) -> int:
    """Bytes of the arrays and buffers ``value`` holds, through dataclasses, containers and
    trimesh meshes (with their caches of derived arrays), each object counted once."""
    seen: set[int] = set()
    total = 0
    stack: list[object] = [value]
    while stack:
        item = stack.pop()
        if id(item) in seen:
            continue
        seen.add(id(item))
        if isinstance(item, np.ndarray):
            total += item.nbytes if item.base is None or id(item.base) not in seen else 0
            if item.base is not None:
                seen.add(id(item.base))
        elif isinstance(item, bytes | bytearray | memoryview | str):
            total += len(item)
        elif isinstance(item, trimesh.Trimesh):
            stack.extend((item.vertices, item.faces))
            stack.extend(getattr(getattr(item, "_cache", None), "cache", {}).values())
        elif isinstance(item, dict):
            stack.extend(item.values())
        elif isinstance(item, list | tuple | set | frozenset):
            stack.extend(item)
        elif hasattr(item, "__dataclass_fields__"):
            stack.extend(getattr(item, name) for name in item.__dataclass_fields__)
    return total


class _Lru(OrderedDict[K, V]):
    """A small LRU shared by the worker threads, bounded in entries and, with the other
    caches, in bytes (``LOM_POSED_CACHE_BYTES``): the oldest entries go first, its own, then
    the other caches'.  An entry bigger than the whole budget is made but not kept."""

    every: Final[list[_Lru[Any, Any]]] = []
    lock: Final = threading.RLock()
    """One lock for every cache: the byte budget is theirs together."""

    def __init__(self, size: int) -> None:
        super().__init__()
        self.size = size
        self.weights: dict[K, int] = {}
        self.bytes = 0
        _Lru.every.append(self)

    def put(self, key: K, value: V) -> None:
        weighs = weight(value) + ENTRY_BYTES
        budget = get_settings().posed_cache_bytes
        with self.lock:
            self._drop(key)
            if weighs > budget:
                return
            self[key] = value
            self.weights[key] = weighs
            self.bytes += weighs
            while len(self) > self.size:
                self._drop(next(iter(self)))
            for cache in [self, *(c for c in _Lru.every if c is not self)]:
                while cached_bytes() > budget and cache:
                    cache._drop(next(iter(cache)))

    def _drop(self, key: K) -> None:
        if key in self:
            del self[key]
            self.bytes -= self.weights.pop(key)

    def clear(self) -> None:
        with self.lock:
            super().clear()
            self.weights.clear()
            self.bytes = 0

    def get_or_make(self, key: K, make: Callable[[], V]) -> V:
        with self.lock:
            if key in self:
                self.move_to_end(key)
                return self[key]
        value = make()
        self.put(key, value)
        return value


def cached_bytes() -> int:
    """Bytes the posed-mesh caches hold now, as they weigh their entries."""
    with _Lru.lock:
        return sum(c.bytes for c in _Lru.every)


@dataclass(frozen=True, slots=True)
class _Read:
    """A stored mesh as read once: its triangles in the file's frame (+z up), and colour."""

    mesh: trimesh.Trimesh
    colour: tuple[float, float, float, float] | None


_meshes: _Lru[str, _Read] = _Lru(MESH_CACHE)
_parts: _Lru[tuple[str, str], Part] = _Lru(PART_CACHE)
_templates: _Lru[tuple[Hashable, ...], gltf.SceneTemplate] = _Lru(TEMPLATE_CACHE)


@dataclass(frozen=True, slots=True)
class MeshFile:
    """Where a node's mesh is stored: a node file, and the mesh's pose in the node's frame."""

    node: str
    index: int
    pose: NDArray[np.float64]
    colour: tuple[float, float, float, float] | None = None


@dataclass(frozen=True, slots=True)
class Part:
    """One member of a posed model, as its document describes it."""

    id: str
    etag: str
    updated_at: datetime
    parent: str | None
    frame: NDArray[np.float64]
    """``(4, 4) float``: the node's pose in its parent's frame."""
    joints: tuple[Joint, ...]
    current: dict[str, float]
    mesh: MeshFile | None


@dataclass(frozen=True, slots=True)
class Posed:
    """A rendered model: its bytes, media type, strong validator and provenance."""

    data: bytes
    media_type: str
    etag: str
    updated_at: datetime
    source_index: int


def part_of(member: Document) -> Part:
    document = orjson.loads(member.body)
    localisation = LocalisationModel.model_validate(document["lom"]["localisation"])
    values = {
        nv["name"]: nv.get("value")
        for block in _blocks(document["lom"]["control"])
        for nv in block["network_variables"]
    }
    current = {}
    for joint in localisation.joints:
        value = values.get(joint.variable) if joint.variable else None
        current[joint.name] = float(value) if isinstance(value, int | float) else joint.neutral_deg
    mesh = None
    for representation in localisation.representations:
        if representation.kind != "mesh":
            continue
        found = node_file_in(representation.uri)
        if found is not None:
            # the mesh's own pose in the node's frame, after scaling its units to metres
            scale = np.diag([*[METRES_PER[representation.units]] * 3, 1.0])
            placed = kinematics.pose_matrix(representation.pose) @ scale
            mesh = MeshFile(*found, placed)
            break
    pose = localisation.pose
    return Part(
        id=member.id,
        etag=member.etag,
        updated_at=datetime.fromisoformat(document["updated_at"]),
        parent=pose.parent if pose is not None else None,
        frame=kinematics.pose_matrix(pose) if pose is not None else np.eye(4),
        joints=tuple(localisation.joints),
        current=current,
        mesh=mesh,
    )


def _blocks(control: Mapping[str, object]) -> Iterable[Mapping[str, list[dict[str, object]]]]:
    node_object = control.get("node_object")
    if isinstance(node_object, dict):
        yield node_object
    blocks = control.get("blocks")
    if isinstance(blocks, list):
        yield from blocks


def angles_for(part: Part, mode: PoseMode, given: Mapping[str, float]) -> dict[str, float]:
    """The joints' angles: ``given`` ones (checked against the limits), the rest by ``mode``."""
    base = part.current if mode == "current" else {j.name: j.neutral_deg for j in part.joints}
    if given:
        checked = kinematics.check_angles(part.joints, given)
        return {**base, **{k: checked[k] for k in given}}
    return base


def node_mesh(
    store: robots.SiteStore,
    node_id: str,
    file_format: Format,
    mode: PoseMode,
    given: Mapping[str, float],
) -> Posed:
    """The node's mesh in its own frame, turned by its joints."""
    part = part_of(store.member(node_id))
    if part.mesh is None:
        raise NotFound(
            f"node {node_id!r} has no mesh among its localisation representations",
            loc=("localisation",),
        )
    angles = angles_for(part, mode, given)
    template, shape = _template(store, [part], roots=[part.id])
    transforms = {part.id: gltf.Transform.of(kinematics.joint_matrix(part.joints, angles))}
    data = _render(template, transforms, file_format)
    key = f"node|{part.etag}|{shape}|{file_format}|{sorted(angles.items())}"
    return Posed(data, MEDIA_TYPES[file_format], _tag(key), part.updated_at, part.mesh.index)


Versions = list[tuple[str, str, tuple[str, ...]]]


def scene_tag(
    store: robots.SiteStore, site: str, file_format: Format, mode: PoseMode
) -> tuple[str, Versions]:
    """The scene's validator, from the members' and their files' versions (no document read),
    and those versions, for :func:`scene` to go on from."""
    found = store.versions(site)
    if not found:
        raise NotFound(f"no robot {site!r}", loc=("robot",))
    return _tag(f"scene|{site}|{found}|{file_format}|{mode}"), found


def scene(
    store: robots.SiteStore,
    site: str,
    file_format: Format,
    mode: PoseMode,
    found: Versions | None = None,
) -> Posed:
    """Every member of the robot at its pose, one glTF node each, parents as their poses say.

    Members are parsed once per version: when one leg moves, one document is read.
    ``found`` is what :func:`scene_tag` read, so a request reads the versions once.
    """
    posed = _scene(store, site, file_format, mode, found, warm_only=False)
    assert posed is not None  # only a warm-only call comes back empty
    return posed


def warm_scene(
    store: robots.SiteStore, site: str, file_format: Format, mode: PoseMode, found: Versions
) -> Posed | None:
    """:func:`scene` if the robot's meshes are already packed, else None.

    For the event loop: loading and packing meshes takes tens of milliseconds,
    which every other request on the loop would wait for, so a cold scene is
    left to a worker thread (the route), and the loop renders it from then on.
    """
    return _scene(store, site, file_format, mode, found, warm_only=True)


def _scene(
    store: robots.SiteStore,
    site: str,
    file_format: Format,
    mode: PoseMode,
    found: Versions | None,
    *,
    warm_only: bool,
) -> Posed | None:
    if found is None:
        _, found = scene_tag(store, site, file_format, mode)
    fresh = store.documents([i for i, tag, _ in found if (i, tag) not in _parts])
    read = {member.id: part_of(member) for member in fresh}
    for part in read.values():
        _parts.put((part.id, part.etag), part)
    parts = [
        read.get(i) or _parts.get_or_make((i, tag), partial(_part, store, i)) for i, tag, _ in found
    ]
    if not any(p.mesh is not None for p in parts):
        raise NotFound(f"no robot {site!r}: no node of that site has a mesh", loc=("robot",))
    roots = robot_roots(site, parts)
    try:
        known = store.files_of(site)
        template, _ = _template(store, parts, roots, known, warm_only=warm_only)
    except _Cold:
        return None
    transforms = {
        p.id: gltf.Transform.of(
            p.frame @ kinematics.joint_matrix(p.joints, angles_for(p, mode, {}))
        )
        for p in parts
    }
    data = _render(template, transforms, file_format)
    index = next(p.mesh.index for p in parts if p.mesh is not None)
    return Posed(
        data,
        MEDIA_TYPES[file_format],
        # the versions of what was drawn: a member or file may have changed since ``found``
        # was read (on PostgreSQL each statement sees its own snapshot)
        _tag(f"scene|{site}|{_versions(parts, known)}|{file_format}|{mode}"),
        max(p.updated_at for p in parts),
        index,
    )


def robot_roots(site: str, parts: Sequence[Part]) -> list[str]:
    """The members no other member carries, once the tree is known to be one.

    A robot's meshes must be its members' own files: the scene's validator
    is made from the members' file versions alone, so a mesh elsewhere could
    change without the scene's ETag changing.  Poses whose parents go round
    in a circle place nothing and are refused too.
    """
    ids = {p.id for p in parts}
    parent = {p.id: p.parent for p in parts if p.parent in ids}
    for p in parts:
        if p.mesh is not None and p.mesh.node not in ids:
            raise Invalid(
                f"{p.id}'s mesh is a file of {p.mesh.node!r}, which is not part of robot {site!r}",
                loc=(p.id, "localisation", "representations"),
            )
        seen = {p.id}
        at = p.id
        while at in parent:
            at = parent[at]
            if at in seen:
                raise Invalid(
                    f"the poses of robot {site!r} go round in a circle through {p.id!r}",
                    loc=(p.id, "localisation", "pose", "parent"),
                )
            seen.add(at)
    return [p.id for p in parts if p.id not in parent]


def _part(store: robots.SiteStore, node_id: str) -> Part:
    return part_of(store.member(node_id))


def _versions(
    parts: list[Part], known: Mapping[tuple[str, int], robots.FileColumns]
) -> list[tuple[str, str, tuple[str, ...]]]:
    """What :func:`scene_tag` reads, made of the documents and files a scene drew."""
    by_node: dict[str, list[tuple[int, str]]] = {p.id: [] for p in parts}
    for (node_id, index), columns in known.items():
        if node_id in by_node:
            by_node[node_id].append((index, columns.sha256))
    return [(p.id, p.etag, tuple(d for _, d in sorted(by_node[p.id]))) for p in parts]


def _render(
    template: gltf.SceneTemplate, transforms: Mapping[str, gltf.Transform], file_format: Format
) -> bytes:
    if file_format == "glb":
        return template.glb(transforms)
    if file_format == "gltf":
        return template.gltf(transforms)
    return template.export(transforms, file_format)


def _tag(key: str) -> str:
    return "posed:" + hashlib.sha256(key.encode()).hexdigest()[:32]


class _Cold(Exception):
    """A warm-only call found the scene not packed yet."""


def _template(
    store: robots.SiteStore,
    parts: list[Part],
    roots: list[str],
    known: Mapping[tuple[str, int], robots.FileColumns] | None = None,
    *,
    warm_only: bool = False,
) -> tuple[gltf.SceneTemplate, str]:
    """The packed scene for these parts (cached by their tree and mesh contents).

    ``known`` holds files already read (a scene reads its site's in one query).
    With ``warm_only``, :class:`_Cold` unless it is cached.
    """
    sources = {p.id: _source(store, p.mesh, known or {}) for p in parts if p.mesh is not None}
    children: dict[str, list[str]] = {p.id: [] for p in parts}
    for p in parts:
        if p.parent in children and p.id not in roots:
            children[p.parent].append(p.id)
    shape = tuple((p.id, tuple(children[p.id]), sources.get(p.id, ("", ""))[1]) for p in parts)
    key = (shape, tuple(roots))

    def make() -> gltf.SceneTemplate:
        meshes: dict[str, gltf.Part] = {}  # by mesh key, named after the file
        for p in parts:
            if p.mesh is not None:
                stored, mesh_key = sources[p.id]
                if mesh_key not in meshes:
                    mesh, colour = _mesh(store, stored, p.mesh.pose)
                    base = stored.info.name.rsplit(".", 1)[0] or "mesh"
                    taken = {m.name for m in meshes.values()}
                    name, n = base, 1
                    while name in taken:  # two files may share a name: parts may not
                        n += 1
                        name = f"{base}-{n}"
                    meshes[mesh_key] = gltf.Part(name, mesh, colour or gltf.NEUTRAL_GREY)
        nodes = [
            gltf.Node(
                p.id,
                meshes[sources[p.id][1]].name if p.id in sources else None,
                tuple(children[p.id]),
            )
            for p in parts
        ]
        return gltf.SceneTemplate(list(meshes.values()), nodes, roots)

    if warm_only and key not in _templates:
        raise _Cold
    return _templates.get_or_make(key, make), hashlib.sha256(repr(key).encode()).hexdigest()[:16]


def _source(
    store: robots.SiteStore, mesh: MeshFile, known: Mapping[tuple[str, int], robots.FileColumns]
) -> tuple[files.Stored, str]:
    if mesh.index in files.GENERATED:
        # checked before any read: the stores would otherwise disagree (a session generates
        # the file and finds it is not a mesh, the event loop's connection finds no row)
        raise Invalid(
            f"file {mesh.index} of {mesh.node!r} is made from the control model, not a mesh",
            loc=("localisation",),
        )
    columns = known.get((mesh.node, mesh.index))
    if columns is None:
        stored = store.file(mesh.node, mesh.index)
    else:
        stored = files.Stored(
            files.info(
                columns.node,
                columns.index,
                columns.name,
                columns.media_type,
                columns.sha256,
                columns.size,
                columns.created_at,
            )
        )
    pose_key = hashlib.sha256(np.round(mesh.pose, 12).tobytes()).hexdigest()[:8]
    return stored, f"{stored.info.sha256[:24]}{pose_key}"


def _mesh(
    store: robots.SiteStore, stored: files.Stored, pose: NDArray[np.float64]
) -> tuple[trimesh.Trimesh, tuple[float, float, float, float] | None]:
    """The stored mesh moved by ``pose``, and its own colour; read in a loader process
    (bounded like an upload, :mod:`models3d.loader`) once per content."""

    def load() -> _Read:
        data = store.content(stored)
        kind = mesh_format(stored.info.name, stored.info.media_type)
        if kind is None:
            raise Invalid(f"file {stored.info.index} is not a mesh", loc=("localisation",))
        try:
            read = validate.read_mesh(data, kind, MeshLimits.of(get_settings()))
        except Invalid as exc:
            raise type(exc)(
                f"mesh file {stored.info.index}: {exc.message}",
                loc=("localisation",),
                extra=exc.extra,
            ) from exc
        return _Read(trimesh.Trimesh(read.vertices, read.faces, process=False), read.colour)

    read = _meshes.get_or_make(stored.info.sha256, load)
    mesh = read.mesh.copy()
    mesh.apply_transform(pose)
    return mesh, read.colour


def flatten(loaded: object) -> trimesh.Trimesh:
    """One mesh in the file's frame: a scene's geometry moved by its node transforms."""
    mesh = loaded.to_mesh() if isinstance(loaded, trimesh.Scene) else loaded
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise Invalid("the mesh file holds no triangles", loc=("localisation",))
    return mesh


def animation(store: robots.SiteStore, site: str, samples: Sequence[PoseSample]) -> bytes:
    """The robot replaying ``samples``: a GLB whose animation moves each joint in turn.

    Each joint is a glTF node of its own turning about one axis, so the
    viewer's interpolation of a rotation (slerp) is exactly a linear one of
    the servo angle between samples.  Times start at 0 with the first sample;
    a joint a sample leaves out keeps its angle.  Every jointed node starts at
    its neutral pose at time 0, whenever its first sample comes.
    """
    found = store.versions(site)
    if not found:
        raise NotFound(f"no robot {site!r}", loc=("robot",))
    parts = [part_of(m) for m in store.documents([i for i, _, _ in found])]
    by_id = {p.id: p for p in parts}
    # a node that has left the robot since it was recorded is not drawn: its samples go
    samples = [s for s in samples if s.node in by_id]
    if not samples:
        raise NotFound(f"no recorded pose of robot {site!r} names one of its nodes", loc=("from",))
    for i, sample in enumerate(samples):
        known = {j.name for j in by_id[sample.node].joints}
        for name in sample.joints:
            if name not in known:
                raise Invalid(f"node {sample.node!r} has no joint {name!r}", loc=(i, name))
    roots = robot_roots(site, parts)
    template = _chain_template(store, parts, roots, store.files_of(site))
    start = samples[0].t
    angles = {p.id: {j.name: j.neutral_deg for j in p.joints} for p in parts}
    timelines: dict[str, tuple[list[float], list[dict[str, float]]]] = {}
    for sample in samples:
        angles[sample.node] = {**angles[sample.node], **sample.joints}
        times, states = timelines.setdefault(sample.node, ([0.0], [_neutral(by_id[sample.node])]))
        # times are written as float32: two that would be one there are one instant
        at = float(np.float32(sample.t - start))
        if at <= times[-1]:
            states[-1] = dict(angles[sample.node])  # the same instant again: the later wins
        else:
            times.append(at)
            states.append(dict(angles[sample.node]))
    transforms: dict[str, gltf.Transform] = {}
    for p in parts:
        transforms.update(_chain_transforms(p, {j.name: j.neutral_deg for j in p.joints}))
    tracks = []
    for node_id, (times, states) in timelines.items():
        per_state = [_chain_transforms(by_id[node_id], s) for s in states]
        for name in per_state[0]:
            tracks.append(gltf.Track(name, times, [t[name] for t in per_state]))
    return template.glb(transforms, tracks)


def _neutral(part: Part) -> dict[str, float]:
    return {j.name: j.neutral_deg for j in part.joints}


def check_samples(store: robots.SiteStore, site: str, samples: Sequence[PoseSample]) -> None:
    """Refuse a recording that names a node outside the robot, or a joint the node lacks or
    beyond its limits: one bad sample would otherwise spoil every animation that covers it."""
    found = store.versions(site)
    if not found:
        raise NotFound(f"no robot {site!r}", loc=("robot",))
    parts = {p.id: p for p in (part_of(m) for m in store.documents([i for i, _, _ in found]))}
    for i, sample in enumerate(samples):
        part = parts.get(sample.node)
        if part is None:
            raise NotFound(
                f"node {sample.node!r} is not part of robot {site!r}", loc=("samples", i, "node")
            )
        try:
            kinematics.check_angles(part.joints, sample.joints)
        except Invalid as exc:
            raise exc.at(("samples", i, "joints")) from exc


def _chain_names(part: Part) -> list[str]:
    """The glTF nodes of a part: its own (frame and first joint), then one per further joint."""
    return [part.id, *(f"{part.id}/{j.name}" for j in part.joints[1:])]


def _chain_transforms(part: Part, angles: Mapping[str, float]) -> dict[str, gltf.Transform]:
    names = _chain_names(part)
    if not part.joints:
        return {part.id: gltf.Transform.of(part.frame)}
    first = part.joints[0]
    out = {
        names[0]: gltf.Transform.of(
            part.frame @ kinematics.rotation(first.axis, angles[first.name])
        )
    }
    for name, joint in zip(names[1:], part.joints[1:], strict=True):
        out[name] = gltf.Transform.of(kinematics.rotation(joint.axis, angles[joint.name]))
    return out


def _chain_template(
    store: robots.SiteStore,
    parts: list[Part],
    roots: list[str],
    known: Mapping[tuple[str, int], robots.FileColumns],
) -> gltf.SceneTemplate:
    """Like the scene's template, with a node per joint and the mesh on the last."""
    flat = _template(store, parts, roots, known)[0]
    drawn = {n.name: n.part for n in flat.nodes}
    nodes: list[gltf.Node] = []
    for p in parts:
        names = _chain_names(p)
        children = tuple(c.id for c in parts if c.parent == p.id and c.id not in roots)
        for k, name in enumerate(names):
            last = k == len(names) - 1
            nodes.append(
                gltf.Node(
                    name,
                    drawn[p.id] if last else None,
                    children if last else (names[k + 1],),
                )
            )
    key = ("chain", tuple((n.name, n.part, n.children) for n in nodes), tuple(roots))
    return _templates.get_or_make(key, lambda: gltf.SceneTemplate(flat.parts, nodes, roots))
