"""``lom seed elma``: the ELMA robot and the laboratory, written in one import."""

from __future__ import annotations

import json

from sqlalchemy.orm import Session

from lom.bundle import Bundle, ImportReport
from lom.errors import Invalid
from lom.node import NodeCreate
from models3d.validate import inspect_mesh
from sim_bridge import elma, laboratory
from storage import bundle, files, nodes
from storage.files.blobs import BlobStore


def demo_bundle() -> Bundle:
    robot_types, shas = elma.device_types()
    return Bundle(
        device_types=[*robot_types, *laboratory.device_types()],
        nodes=[*elma.nodes(shas), *laboratory.nodes()],
    )


def seed(session: Session, blobs: BlobStore, *, only_if_empty: bool = True) -> ImportReport | None:
    """Write the demo, ELMA's meshes with it; a database holding any node is left alone
    unless ``only_if_empty`` is false."""
    if only_if_empty and nodes.count(session) > 0:
        return None
    demo = demo_bundle()
    report = bundle.import_bundle(session, demo.device_types, demo.nodes, mode="create")
    _store_meshes(session, blobs, elma.SITE)
    return report


def _store_meshes(session: Session, blobs: BlobStore, robot: str) -> None:
    """ELMA's GLBs as the localisation files of ``robot``'s nodes (stored once: by sha256)."""
    for node_id, (name, data) in elma.meshes().items():
        files.put(
            session,
            blobs,
            node_id.replace(f"{elma.SITE}-", f"{robot}-", 1),
            elma.MESH_INDEX,
            name=name,
            media_type="model/gltf-binary",
            data=data,
            mesh=inspect_mesh(data, "glb"),
        )


def copy_of_elma(number: int) -> tuple[str, list[NodeCreate]]:
    """Another ELMA, robot ``elma-<number>``: its nodes renamed, rewired among themselves,
    and given neuron ids of their own."""
    if not 2 <= number <= 255:
        raise Invalid("robots are numbered 2 to 255 (the first is elma)", loc=("robots",))
    robot = f"{elma.SITE}-{number}"
    _, shas = elma.device_types()
    out = []
    for node in elma.nodes(shas):
        text = json.dumps(node.model_dump(mode="json", exclude_none=True))
        text = text.replace(f'"{elma.HEAD}"', f'"{robot}-head"')
        text = text.replace('"elma-leg-', f'"{robot}-leg-').replace("/elma-leg-", f"/{robot}-leg-")
        text = text.replace(f"/{elma.HEAD}/", f"/{robot}-head/")
        doc = json.loads(text)
        doc["location"]["site"] = robot
        doc["neuron_id"] = f"05E2{number:06X}{doc['neuron_id'][-2:]}"
        out.append(NodeCreate.model_validate(doc))
    return robot, out


def seed_copies(session: Session, blobs: BlobStore, count: int) -> list[str]:
    """ELMA robots 2 to ``count`` beside the first (which must be there), meshes included."""
    robots = []
    for number in range(2, count + 1):
        robot, made = copy_of_elma(number)
        bundle.import_bundle(session, [], made, mode="create")
        _store_meshes(session, blobs, robot)
        robots.append(robot)
    return robots
