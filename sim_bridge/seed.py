"""``lom seed elma``: the ELMA robot and the laboratory, written in one import."""

from __future__ import annotations

from sqlalchemy.orm import Session

from lom.transfer import Bundle, ImportReport
from sim_bridge import elma, laboratory
from storage import bundle, nodes


def demo_bundle() -> Bundle:
    robot_types, shas = elma.device_types()
    return Bundle(
        device_types=[*robot_types, *laboratory.device_types()],
        nodes=[*elma.nodes(shas), *laboratory.nodes()],
    )


def seed(session: Session, *, only_if_empty: bool = True) -> ImportReport | None:
    """Write the demo; with ``only_if_empty`` a database that holds any node is left alone."""
    if only_if_empty and nodes.count(session) > 0:
        return None
    demo = demo_bundle()
    return bundle.import_bundle(session, demo.device_types, demo.nodes, mode="create")
