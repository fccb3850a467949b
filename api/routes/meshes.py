"""Posed localisation meshes: one node at its joints' angles, or a whole robot's scene."""

from __future__ import annotations

import hashlib
import math
from typing import Annotated, Any

from anyio import CapacityLimiter, to_thread
from fastapi import Path, Query, Request, Response

from api import downloads
from api.auth import READ, SIM
from api.deps import BlobsDep, DatabaseDep, FileReadsDep, SessionDep, parse_etags
from api.media import JSON_ONLY
from api.responses import matches, not_modified
from api.routes import resource_router
from lom import files as lom_files
from lom.errors import Invalid, NotFound
from lom.poses import PoseRecording
from lom.types import NodeId
from sim_bridge import posing
from storage import pose_log
from storage.runtime.loop import robots
from storage.types import utcnow

router = resource_router(tags=["meshes"])
RENDERING = CapacityLimiter(1)
"""Rendering is short pure-Python work: on more threads it only fights for the GIL
(measured: four threads gave half the rate of one, at twice the CPU per scene)."""
FormatQuery = Annotated[posing.Format, Query(description="glb and gltf keep the scene graph")]
PoseQuery = Annotated[
    posing.PoseMode, Query(description="current: the joints' output variables; neutral")
]
RESERVED = frozenset({"format", "pose"})
MESH_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {"content": {media: {} for media in sorted(lom_files.MESH_MEDIA)}},
    206: {"description": "The ranges asked for"},
    304: {"description": "The pose has not moved"},
}


JOINT_ANGLES = {
    "name": "angles",
    "in": "query",
    "style": "form",
    "explode": True,  # each joint its own parameter: ?alpha=10&beta=-5
    "description": "Joint angles in degrees, by joint name (checked against its limits)",
    "schema": {"type": "object", "additionalProperties": {"type": "number"}},
}
"""How OpenAPI spells parameters of any name; api.routes.Route takes them on its word."""


def _given_angles(request: Request) -> dict[str, float]:
    """Query parameters other than format and pose are joint angles in degrees."""
    out = {}
    for key, value in request.query_params.multi_items():
        if key in RESERVED:
            continue
        try:
            angle = float(value)
        except ValueError:
            angle = math.nan
        if not math.isfinite(angle):
            raise Invalid(f"{key} is an angle in degrees, not {value!r}", loc=(key,))
        out[key] = angle
    return out


@router.get(
    "/nodes/{node_id}/localisation/mesh",
    response_class=Response,
    responses=MESH_RESPONSES,
    dependencies=[READ],
    openapi_extra={"parameters": [JOINT_ANGLES]},
)
async def get_node_mesh(
    request: Request,
    database: DatabaseDep,
    blobs: BlobsDep,
    reads: FileReadsDep,
    node_id: NodeId,
    format: FormatQuery = "glb",
    pose: PoseQuery = "current",
) -> Response:
    """The node's mesh in its own frame, turned by its joints: ``?alpha=10&beta=-5`` gives
    angles in degrees (checked against the joints' limits); the others follow ``pose``."""
    given = _given_angles(request)

    def render() -> posing.Posed:
        with database.read() as session:
            store = robots.SessionStore(session, blobs)
            return posing.node_mesh(store, node_id, format, pose, given)

    posed = await to_thread.run_sync(render, limiter=RENDERING)
    stored = downloads.generated(posed, f"{node_id}.{format}", request.url.path)
    return await downloads.serve(reads, stored, request)


@router.get(
    "/robots/{robot}/scene.{format}",
    response_class=Response,
    responses=MESH_RESPONSES,
    dependencies=[READ],
)
async def get_robot_scene(
    request: Request,
    database: DatabaseDep,
    blobs: BlobsDep,
    reads: FileReadsDep,
    robot: Annotated[str, Path(description="The robot's site, e.g. elma")],
    format: posing.Format,
    pose: PoseQuery = "current",
) -> Response:
    """The robot's members at their poses: in GLB and glTF one node per member carrying its
    transform (nothing baked); STL, OBJ and PLY bake the transforms into the vertices.

    A viewer polling with ``If-None-Match`` gets 304 until a member or its files change,
    decided without building the scene.  On a SQLite file ``api.fast_paths`` answers
    this route ahead of the router."""
    wanted = parse_etags(request.headers.get("if-none-match"), weak=True)

    def render() -> posing.Posed | str:
        with database.read() as session:
            store = robots.SessionStore(session, blobs)
            tag, found = posing.scene_tag(store, robot, format, pose)
            if matches(tag, wanted):
                return tag
            return posing.scene(store, robot, format, pose, found)

    posed = await to_thread.run_sync(render, limiter=RENDERING)
    if isinstance(posed, str):
        return not_modified(posed)
    stored = downloads.generated(posed, f"scene.{format}", request.url.path)
    return await downloads.serve(reads, stored, request)


@router.post("/robots/{robot}/poses", status_code=201, dependencies=[SIM, *JSON_ONLY])
def record_poses(
    session: SessionDep, blobs: BlobsDep, robot: Annotated[str, Path()], body: PoseRecording
) -> dict[str, int]:
    """Append samples (seconds of the recording's own clock, joint angles in degrees); each
    names a node of the robot and joints it has, within their limits."""
    posing.check_samples(robots.SessionStore(session, blobs), robot, body.samples)
    return {"recorded": pose_log.record(session, robot, body.samples)}


@router.get(
    "/robots/{robot}/animation.glb",
    response_class=Response,
    responses=MESH_RESPONSES,
    dependencies=[READ],
)
async def get_robot_animation(
    request: Request,
    database: DatabaseDep,
    blobs: BlobsDep,
    reads: FileReadsDep,
    robot: Annotated[str, Path()],
    start: Annotated[float | None, Query(alias="from", ge=0, allow_inf_nan=False)] = None,
    stop: Annotated[float | None, Query(alias="to", ge=0, allow_inf_nan=False)] = None,
) -> Response:
    """The recorded poses from ``from`` to ``to`` (seconds) as a glTF animation of the robot:
    one node per joint, linear in the servo angles, so any glTF viewer replays the walk."""

    def render() -> posing.Posed:
        with database.read() as session:
            samples = pose_log.read(session, robot, start, stop)
            if not samples:
                raise NotFound(
                    f"robot {robot!r} has no poses recorded in that interval", loc=("from",)
                )
            data = posing.animation(robots.SessionStore(session, blobs), robot, samples)
        tag = "anim:" + hashlib.sha256(data).hexdigest()[:32]
        return posing.Posed(data, "model/gltf-binary", tag, utcnow(), 0)

    posed = await to_thread.run_sync(render, limiter=RENDERING)
    stored = downloads.generated(posed, "animation.glb", request.url.path)
    return await downloads.serve(reads, stored, request)
