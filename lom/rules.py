"""Rules that span several fields of one node, reported with exact paths.

Pydantic checks each field on its own; the rules here need the whole node
(a performance block naming a variable of the control model, an edge back to
the node itself).  Rules that need other nodes live in the storage services.
"""

from __future__ import annotations

from collections.abc import Iterator

from lom.control import FunctionalBlock, NvRef
from lom.errors import Invalid, Issue, LimitExceeded, Loc
from lom.node import NodeCreate

LOM: Loc = ("lom",)


def check_node(node: NodeCreate, *, nv_limit: int) -> None:
    """Raise :class:`Invalid` listing every broken rule, or return."""
    issues = [
        *_control(node),
        *_performance(node),
        *_joints(node),
        *_features(node),
        *_adjacency(node),
    ]
    if issues:
        raise Invalid(issues[0].message, issues=issues)
    count = len(node.lom.control.variables())
    if count > nv_limit:
        raise LimitExceeded(
            f"{count} network variables, but this device allows at most {nv_limit}",
            loc=(*LOM, "control"),
        )


def located_blocks(node: NodeCreate) -> list[tuple[Loc, FunctionalBlock]]:
    """The node object (if any) and the blocks, each with its path in the node document."""
    control = node.lom.control
    located: list[tuple[Loc, FunctionalBlock]] = [
        ((*LOM, "control", "blocks", i), b) for i, b in enumerate(control.blocks)
    ]
    if control.node_object is not None:
        located.insert(0, ((*LOM, "control", "node_object"), control.node_object))
    return located


def connections(node: NodeCreate) -> Iterator[tuple[Loc, str, NvRef, str]]:
    """Every connection of the node: its path, the source variable's name, its target and the
    source variable's type."""
    for loc, block in located_blocks(node):
        for j, nv in enumerate(block.network_variables):
            for k, target in enumerate(nv.connections):
                yield (*loc, "network_variables", j, "connections", k), nv.name, target, nv.type


def connection_issue(
    loc: Loc, target: NvRef, source_type: str, found: tuple[str, str] | None, *, node_known: bool
) -> Issue | None:
    """What is wrong with a connection, given the target's (direction, type) if it exists."""
    if not node_known:
        return Issue((*loc, "node"), f"no node {target.node!r}")
    if found is None:
        return Issue((*loc, "nv"), f"{target.node!r} has no network variable {target.nv!r}")
    direction, target_type = found
    if direction != "in":
        return Issue((*loc, "nv"), f"{target.node}/{target.nv} is an output; connect to inputs")
    if target_type != source_type:
        return Issue((*loc, "nv"), f"{target.node}/{target.nv} is {target_type}, not {source_type}")
    return None


def _control(node: NodeCreate) -> Iterator[Issue]:
    blocks: set[str] = set()
    variables: set[str] = set()
    for loc, block in located_blocks(node):
        if block.name in blocks:
            yield Issue((*loc, "name"), f"two functional blocks are named {block.name!r}")
        blocks.add(block.name)
        for j, nv in enumerate(block.network_variables):
            nv_loc = (*loc, "network_variables", j)
            if nv.name in variables:
                yield Issue((*nv_loc, "name"), f"two network variables are named {nv.name!r}")
            variables.add(nv.name)
            for k, target in enumerate(nv.connections):
                if target.node == node.id and target.nv == nv.name:
                    yield Issue((*nv_loc, "connections", k), "a variable cannot feed itself")


def _performance(node: NodeCreate) -> Iterator[Issue]:
    names = {nv.name for nv in node.lom.control.variables()}
    for i, block in enumerate(node.lom.performance.blocks):
        for side in ("inputs", "outputs"):
            for j, name in enumerate(getattr(block, side)):
                if name not in names:
                    yield Issue(
                        (*LOM, "performance", "blocks", i, side, j),
                        f"{name!r} is not a network variable of this node's control model",
                    )


def _joints(node: NodeCreate) -> Iterator[Issue]:
    """A joint's variable is an output of the node that carries degrees."""
    variables = {nv.name: nv for nv in node.lom.control.variables()}
    for i, joint in enumerate(node.lom.localisation.joints):
        if joint.variable is None:
            continue
        loc = (*LOM, "localisation", "joints", i, "variable")
        nv = variables.get(joint.variable)
        if nv is None:
            yield Issue(loc, f"the node has no network variable {joint.variable!r}")
        elif nv.direction != "out" or nv.type != "SNVT_angle_deg":
            yield Issue(
                loc,
                f"{joint.variable} must be an output of type SNVT_angle_deg "
                f"(it is an {nv.direction}put of {nv.type})",
            )


def _features(node: NodeCreate) -> Iterator[Issue]:
    guids: set[str] = set()
    for i, feature in enumerate(node.lom.static_features.features):
        if feature.guid in guids:
            yield Issue(
                (*LOM, "static_features", "features", i, "guid"),
                f"guid {feature.guid!r} appears twice",
            )
        guids.add(feature.guid)
    tags: set[str] = set()
    for i, tag in enumerate(node.lom.dynamic_features.tags):
        if tag.tag in tags:
            yield Issue(
                (*LOM, "dynamic_features", "tags", i, "tag"), f"tag {tag.tag!r} appears twice"
            )
        tags.add(tag.tag)


def _adjacency(node: NodeCreate) -> Iterator[Issue]:
    seen: set[tuple[str, str]] = set()
    for i, edge in enumerate(node.lom.adjacency.edges):
        loc = (*LOM, "adjacency", "edges", i)
        if edge.to == node.id:
            yield Issue((*loc, "to"), "a node cannot be adjacent to itself")
        if (edge.to, edge.kind) in seen:
            yield Issue(loc, f"two {edge.kind!r} edges lead to {edge.to!r}")
        seen.add((edge.to, edge.kind))
