"""From a robot's stored nodes to the simulation's node specs.

Each node's behaviour is what its performance-model *reference* resolves to
in the device-type registry: the artefact's blocks, never the copy a node may
carry inline.  A robot whose legs point at another artefact behaves as that
artefact says.  A leg knows which leg it is from its ``cpLegName``
configuration property, the polarising data of the reference chapter; the
brain is the node of kind ``brain``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from typing import Any

import orjson
from pydantic import ValidationError
from sqlalchemy.orm import Session

from lom.errors import Invalid, NotFound, from_validation
from lom.lom import LocalObjectModel
from lom.performance import PerformanceBlock
from sim_bridge import elma
from sim_bridge.sim.run import LEG_CODES, NodeSpec
from storage import nodes, registry

PERFORMANCE_FORMAT = "lom-performance/1"

Resolver = Callable[[str], bytes]
"""A ``perf://`` reference to its artefact's content."""


def blocks_of(ref: str, content: bytes) -> list[PerformanceBlock]:
    """The blocks of a performance-model artefact (JSON ``{"format", "kind", "blocks"}``)."""
    try:
        document = json.loads(content)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise Invalid(
            f"{ref} is not a JSON performance model: {exc}", loc=("performance",)
        ) from exc
    if not isinstance(document, dict) or document.get("format") != PERFORMANCE_FORMAT:
        raise Invalid(
            f"{ref} is not a {PERFORMANCE_FORMAT} performance model", loc=("performance",)
        )
    raw = document.get("blocks")
    if not isinstance(raw, list):
        raise Invalid(f"{ref} lists no blocks", loc=("performance", "blocks"))
    try:
        return [PerformanceBlock.model_validate(block) for block in raw]
    except ValidationError as exc:
        raise from_validation(exc, prefix=("performance", "blocks")) from exc


def node_specs(
    nodes: Iterable[tuple[str, str | None, LocalObjectModel]], resolve: Resolver
) -> list[NodeSpec]:
    """``(id, kind, lom)`` of each member to specs; references are resolved once each."""
    resolved: dict[str, list[PerformanceBlock]] = {}
    out = []
    for node_id, kind, lom in nodes:
        reference = lom.performance.reference
        if reference is None:
            continue  # not a simulated node (a sensor the robot carries, say)
        if reference.ref not in resolved:
            resolved[reference.ref] = blocks_of(reference.ref, resolve(reference.ref))
        leg = None if kind == "brain" else _leg_code(node_id, lom)
        out.append(NodeSpec(node_id, leg, lom.control, resolved[reference.ref]))
    return out


def no_robot(robot: str) -> NotFound:
    """What a missing robot answers: also a robot out of the caller's reach."""
    return NotFound(f"no robot {robot!r} (lom seed elma makes the demo)", loc=("robot",))


def robot_specs(session: Session, robot: str) -> list[NodeSpec]:
    """The stored robot's nodes, each with the blocks its reference resolves to."""
    members = nodes.site_documents(session, robot)
    if not members:
        raise no_robot(robot)
    parsed = []
    for member in members:
        doc = orjson.loads(member.body)
        parsed.append((member.id, doc.get("kind"), LocalObjectModel.model_validate(doc["lom"])))

    def resolve(ref: str) -> bytes:
        found = registry.resolve(session, ref)
        content, _, _ = registry.artefact_content(
            session, found.device_type, found.model, found.version
        )
        return content

    return node_specs(parsed, resolve)


def _leg_code(node_id: str, lom: LocalObjectModel) -> str:
    for block in lom.control.all_blocks():
        for cp in block.configuration_properties:
            if cp.name == "cpLegName":
                code = _lower(cp.value)
                if code in LEG_CODES:
                    return code
                raise Invalid(
                    f"{node_id}'s cpLegName is {cp.value!r}, not one of L1 to R3",
                    loc=(node_id, "control"),
                )
    raise Invalid(
        f"{node_id} is neither the brain nor a leg with a cpLegName", loc=(node_id, "control")
    )


def _lower(value: Any) -> str:
    return value.lower() if isinstance(value, str) else ""


def seed_specs() -> list[NodeSpec]:
    """ELMA as ``lom seed elma`` stores it, resolved without a database."""
    _, shas = elma.device_types()
    contents = elma.artefact_contents()
    return node_specs([(n.id, n.kind, n.lom) for n in elma.nodes(shas)], contents.__getitem__)
