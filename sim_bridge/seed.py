"""``lom seed elma``: the ELMA robot and the laboratory, written in one import."""

from __future__ import annotations

from sqlalchemy.orm import Session

from lom.transfer import Bundle, ImportReport
from models3d.validate import inspect_mesh
from sim_bridge import elma, laboratory
from storage import bundle, files, nodes
from storage.blobs import BlobStore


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
    for node_id, (name, data) in elma.meshes().items():
        files.put(
            session,
            blobs,
            node_id,
            elma.MESH_INDEX,
            name=name,
            media_type="model/gltf-binary",
            data=data,
            mesh=inspect_mesh(data, "glb"),
        )
    return report
