"""ELMA's nodes as LOM documents: a brain in the head and six leg controllers.

The network variables are the ones the simulation drives: each leg takes
commanded alpha and beta angles (centralised positioning), a sequence count
or heartbeat (centralised sequencing and scheduling), an up-leg trigger from
the walk machine and an alpha-balance correction from the brain; it reports
the interpolated servo positions, ground contact and the state of its leg
machines.  Ground contact has an override input, so a lesion can be induced
from outside the node.
"""

from __future__ import annotations

import base64
import hashlib
import json
from typing import Any, Final

from lom.device_types import ArtefactExport, DeviceTypeExport, DeviceTypeVersionExport, State
from lom.files import node_file_uri
from lom.node import NodeCreate
from models3d import elma_body, gltf
from models3d import meshes as solids

HEAD: Final = "elma-head"
VERSION: Final = "1.0.0"
LEG_TYPE: Final = "elma-leg"
BRAIN_TYPE: Final = "elma-brain"
LEG_MODEL: Final = "leg-afsm"
BRAIN_MODEL: Final = "brain"
SITE: Final = "elma"

SERVO_SLEW_DEG_S: Final = 60.0
ALPHA_LIMIT_DEG: Final = 35.0
BETA_LIMIT_DEG: Final = 40.0
BALANCE_HZ: Final = 25.0
OBSTACLE_INHIBIT_S: Final = 2.0
"""How long an obstacle report holds the walk machine's triggers back (an inhibition)."""

# Tripod phase of each leg (in half cycles): {L1, R2, L3} against {R1, L2, R3}.
PHASE: Final = {"l1": 0, "r2": 0, "l3": 0, "r1": 1, "l2": 1, "r3": 1}
NEURON_IDS: Final = {
    "head": "05E1A0000001",
    "l1": "05E1A0000011",
    "l2": "05E1A0000012",
    "l3": "05E1A0000013",
    "r1": "05E1A0000021",
    "r2": "05E1A0000022",
    "r3": "05E1A0000023",
}


def leg_id(leg: str) -> str:
    return f"elma-leg-{leg}"


def _nv(
    name: str,
    direction: str,
    type_: str,
    description: str,
    connections: list[dict[str, str]] | None = None,
    **extra: Any,
) -> dict[str, Any]:
    return {
        "name": name,
        "direction": direction,
        "type": type_,
        "description": description,
        "connections": connections or [],
        **extra,
    }


def _switch(on: bool) -> dict[str, Any]:
    return {"value": 100.0 if on else 0.0, "state": 1 if on else 0}


MESH_INDEX: Final = 2
"""The node file holding each ELMA node's localisation mesh (GLB)."""
MESH_NAMES: Final = {"head": "chassis.glb", "l": "leg-left.glb", "r": "leg-right.glb"}


def leg_joints() -> list[dict[str, Any]]:
    """Alpha then beta, as ``T_body_hip @ Rz(alpha) @ Ry(beta)``; limits are the servos'."""
    return [
        {
            "name": "alpha",
            "axis": "z",
            "min_deg": -ALPHA_LIMIT_DEG,
            "max_deg": ALPHA_LIMIT_DEG,
            "variable": "nvoAlphaPos",
            "label": "Swing, forward positive",
        },
        {
            "name": "beta",
            "axis": "y",
            "min_deg": -BETA_LIMIT_DEG,
            "max_deg": BETA_LIMIT_DEG,
            "variable": "nvoBetaPos",
            "label": "Lift, up positive",
        },
    ]


def meshes() -> dict[str, tuple[str, bytes]]:
    """Each ELMA node's localisation mesh: node id -> (file name, GLB)."""

    def glb(name: str, mesh: Any, colour: tuple[float, float, float, float]) -> bytes:
        part = gltf.Part(name, mesh, colour)
        return gltf.SceneTemplate([part], [gltf.Node(name, name)], [name]).glb({})

    out = {HEAD: (MESH_NAMES["head"], glb("chassis", solids.chassis(), CHASSIS_COLOUR))}
    for side in ("l", "r"):
        data = glb(f"leg-{side}", solids.mounted_leg(side), LEG_COLOUR)
        for leg in elma_body.LEGS:
            if leg[0] == side:
                out[leg_id(leg)] = (MESH_NAMES[side], data)
    return out


CHASSIS_COLOUR: Final = (0.62, 0.64, 0.68, 1.0)
LEG_COLOUR: Final = (0.16, 0.42, 0.78, 1.0)


def mesh_representation(node_id: str, label: str) -> dict[str, Any]:
    return {
        "kind": "mesh",
        "uri": node_file_uri(node_id, MESH_INDEX),
        "media_type": "model/gltf-binary",
        "units": "m",
        "label": label,
    }


NO_OVERRIDE: Final = {"value": 0.0, "state": -1}
"""SNVT_switch with state -1 (undefined): the ground sensor model is not overridden."""


def _node_object() -> dict[str, Any]:
    return {
        "name": "nodeObject",
        "profile": "SFPTnodeObject",
        "profile_number": 0,
        "network_variables": [_nv("nviRequest", "in", "SNVT_obj_request", "Node object requests")],
    }


def leg_control(leg: str) -> dict[str, Any]:
    head = HEAD
    suffix = leg.upper()
    return {
        "node_object": _node_object(),
        "blocks": [
            {
                "name": "alphaPos",
                "profile": "SFPTopenLoopActuator",
                "profile_number": 3,
                "label": "Alpha servo (swing)",
                "network_variables": [
                    _nv("nviAlphaCmd", "in", "SNVT_angle_deg", "Commanded alpha"),
                    _nv("nviAlphaBal", "in", "SNVT_angle_deg", "Alpha balance correction"),
                    _nv(
                        "nvoAlphaPos",
                        "out",
                        "SNVT_angle_deg",
                        "Interpolated alpha",
                        [{"node": head, "nv": f"nviAlphaPos{suffix}"}],
                    ),
                ],
                "configuration_properties": [
                    {
                        "name": "cpSlewRate",
                        "type": "UCPT_slewRate",
                        "value": SERVO_SLEW_DEG_S,
                        "description": "deg/s",
                    },
                    {
                        "name": "cpAlphaLimit",
                        "type": "UCPT_angleLimit",
                        "value": ALPHA_LIMIT_DEG,
                        "description": "deg either side of centre",
                    },
                ],
            },
            {
                "name": "betaPos",
                "profile": "SFPTopenLoopActuator",
                "profile_number": 3,
                "label": "Beta servo (lift)",
                "network_variables": [
                    _nv("nviBetaCmd", "in", "SNVT_angle_deg", "Commanded beta"),
                    _nv("nvoBetaPos", "out", "SNVT_angle_deg", "Interpolated beta"),
                ],
                "configuration_properties": [
                    {
                        "name": "cpBetaLimit",
                        "type": "UCPT_angleLimit",
                        "value": BETA_LIMIT_DEG,
                        "description": "deg either side of level",
                    },
                ],
            },
            {
                "name": "groundContact",
                "profile": "SFPTopenLoopSensor",
                "profile_number": 1,
                "label": "Ground contact (modelled)",
                "network_variables": [
                    _nv(
                        "nvoGroundContact",
                        "out",
                        "SNVT_switch",
                        "Foot on the ground",
                        value=_switch(True),
                    ),
                    _nv(
                        "nviGroundOvr",
                        "in",
                        "SNVT_switch",
                        "Override of the modelled contact; state -1 leaves the model alone",
                        value=NO_OVERRIDE,
                    ),
                ],
            },
            {
                "name": "pathLearning",
                "label": "Learnt leg paths (8 x 8 tiles, 8 directions, two phases)",
                "network_variables": [
                    _nv(
                        "nviLearnIndex",
                        "in",
                        "SNVT_count",
                        "Which learning value nvoLearnValue shows: "
                        "(phase * 64 + column * 8 + row) * 9 + slot; slots 0-7 are the "
                        "directions N to NW, slot 8 the tile's visit count",
                    ),
                    _nv(
                        "nvoLearnValue",
                        "out",
                        "SNVT_count",
                        "The indexed value (probabilities in 1/10000); while learning, "
                        "the value updated last",
                    ),
                ],
            },
            {
                "name": "legMachines",
                "label": "Leg down, alpha advance, up-leg trigger",
                "network_variables": [
                    _nv(
                        "nviLegTrigger", "in", "SNVT_switch", "Up-leg trigger from the walk machine"
                    ),
                    _nv(
                        "nviSeqCount", "in", "SNVT_count", "Sequence count (centralised sequencing)"
                    ),
                    _nv("nviHeartbeat", "in", "SNVT_count", "Heartbeat (distributed positioning)"),
                    _nv(
                        "nvoLegState",
                        "out",
                        "SNVT_count",
                        "State of the leg machines: 0 down, 1 lifted, 2 being set down",
                        [{"node": head, "nv": f"nviLegState{suffix}"}],
                    ),
                ],
                "configuration_properties": [
                    {"name": "cpLegName", "type": "UCPT_legName", "value": suffix},
                    {"name": "cpPhaseShift", "type": "UCPT_phaseShift", "value": PHASE[leg]},
                ],
            },
        ],
    }


def leg_blocks() -> list[dict[str, Any]]:
    return [
        {
            "name": "alphaPos",
            "kind": "servo-slew",
            "inputs": ["nviAlphaCmd", "nviAlphaBal"],
            "outputs": ["nvoAlphaPos"],
            "parameters": {"slew_deg_s": SERVO_SLEW_DEG_S, "limit_deg": ALPHA_LIMIT_DEG},
        },
        {
            "name": "betaPos",
            "kind": "servo-slew",
            "inputs": ["nviBetaCmd"],
            "outputs": ["nvoBetaPos"],
            "parameters": {"slew_deg_s": SERVO_SLEW_DEG_S, "limit_deg": BETA_LIMIT_DEG},
        },
        {
            "name": "groundContact",
            "kind": "ground-contact",
            "inputs": ["nvoAlphaPos", "nvoBetaPos", "nviGroundOvr"],
            "outputs": ["nvoGroundContact"],
            "parameters": {"contact_below_beta_deg": 0.0},
        },
        {
            "name": "legDown",
            "kind": "afsm",
            "inputs": ["nvoGroundContact"],
            "outputs": ["nvoLegState"],
            "parameters": {},
        },
        {
            "name": "alphaAdvance",
            "kind": "afsm",
            "inputs": ["nvoBetaPos", "nviAlphaBal"],
            "outputs": ["nvoLegState"],
            "parameters": {"suppresses": "alphaBalance"},
        },
        {
            "name": "upLegTrigger",
            "kind": "afsm",
            "inputs": ["nviLegTrigger", "nvoBetaPos"],
            "outputs": ["nvoLegState"],
            "parameters": {"suppresses": "legDown"},
        },
        {
            "name": "pathLearning",
            "kind": "path-learning",
            "inputs": ["nviHeartbeat", "nviSeqCount", "nviLearnIndex"],
            "outputs": ["nvoLearnValue", "nvoLegState"],
            "parameters": {
                "tiles": 8,
                "directions": 8,
                "reward": 0.12,
                "penalty": 0.08,
                "small_penalty": 0.04,
            },
        },
        {
            "name": "sequencer",
            "kind": "cpg-index",
            "inputs": ["nviSeqCount", "nviHeartbeat"],
            "outputs": [],
            "parameters": {"phase_cp": "cpPhaseShift"},
        },
    ]


def brain_control() -> dict[str, Any]:
    commands = []
    for leg in elma_body.LEGS:
        s, target = leg.upper(), leg_id(leg)
        commands += [
            _nv(
                f"nvoAlphaCmd{s}",
                "out",
                "SNVT_angle_deg",
                f"Alpha command to {s}",
                [{"node": target, "nv": "nviAlphaCmd"}],
            ),
            _nv(
                f"nvoBetaCmd{s}",
                "out",
                "SNVT_angle_deg",
                f"Beta command to {s}",
                [{"node": target, "nv": "nviBetaCmd"}],
            ),
        ]
    balance = []
    for leg in elma_body.LEGS:
        s, target = leg.upper(), leg_id(leg)
        balance += [
            _nv(f"nviAlphaPos{s}", "in", "SNVT_angle_deg", f"Alpha of {s}"),
            _nv(
                f"nvoAlphaBal{s}",
                "out",
                "SNVT_angle_deg",
                f"Balance correction to {s}",
                [{"node": target, "nv": "nviAlphaBal"}],
            ),
        ]
    walk = [
        _nv(
            f"nvoTrigger{leg.upper()}",
            "out",
            "SNVT_switch",
            f"Up-leg trigger to {leg.upper()}",
            [{"node": leg_id(leg), "nv": "nviLegTrigger"}],
        )
        for leg in elma_body.LEGS
    ]
    walk += [
        _nv(
            f"nviLegState{leg.upper()}", "in", "SNVT_count", f"Leg machines' state of {leg.upper()}"
        )
        for leg in elma_body.LEGS
    ]
    walk += [
        _nv(
            "nvoSeqCount",
            "out",
            "SNVT_count",
            "Sequence count",
            [{"node": leg_id(leg), "nv": "nviSeqCount"} for leg in elma_body.LEGS],
        ),
        _nv(
            "nvoHeartbeat",
            "out",
            "SNVT_count",
            "Heartbeat",
            [{"node": leg_id(leg), "nv": "nviHeartbeat"} for leg in elma_body.LEGS],
        ),
        _nv("nviWalk", "in", "SNVT_switch", "Walk on or off"),
        _nv("nviGait", "in", "SNVT_count", "Gait: 0 tripod, 1 pair, 2 single"),
        _nv(
            "nviObstacle",
            "in",
            "SNVT_switch",
            "Obstacle ahead (the ultrasonic eyes): each report inhibits the walk machine's "
            "triggers for its time constant",
        ),
    ]
    return {
        "node_object": _node_object(),
        "blocks": [
            {
                "name": "positioning",
                "label": "Leg positioning table",
                "network_variables": commands,
            },
            {
                "name": "alphaBalance",
                "label": f"Alpha balance ({BALANCE_HZ:g} Hz)",
                "network_variables": balance,
            },
            {"name": "walk", "label": "Walk machine and sequencer", "network_variables": walk},
        ],
    }


def brain_blocks() -> list[dict[str, Any]]:
    legs = [leg.upper() for leg in elma_body.LEGS]
    return [
        {
            "name": "alphaBalance",
            "kind": "alpha-balance",
            "inputs": [f"nviAlphaPos{s}" for s in legs],
            "outputs": [f"nvoAlphaBal{s}" for s in legs],
            "parameters": {"rate_hz": BALANCE_HZ},
        },
        {
            "name": "walk",
            "kind": "walk-machine",
            "inputs": ["nviWalk", "nviGait", "nviObstacle"] + [f"nviLegState{s}" for s in legs],
            "outputs": [f"nvoTrigger{s}" for s in legs],
            "parameters": {"gaits": ["tripod", "pair", "single"], "inhibit_s": OBSTACLE_INHIBIT_S},
        },
        {
            "name": "sequencer",
            "kind": "cpg-sequencer",
            "inputs": ["nviGait"],
            "outputs": ["nvoSeqCount", "nvoHeartbeat"],
            "parameters": {},
        },
        {
            "name": "positioning",
            "kind": "cpg-table",
            "inputs": ["nviGait"],
            "outputs": [f"nvoAlphaCmd{s}" for s in legs] + [f"nvoBetaCmd{s}" for s in legs],
            "parameters": {},
        },
    ]


def artefact(model: str, kind: str, blocks: list[dict[str, Any]]) -> tuple[ArtefactExport, str]:
    """A performance-model artefact (the blocks as JSON) and its sha256."""
    content = json.dumps(
        {"format": "lom-performance/1", "kind": kind, "blocks": blocks}, indent=2, sort_keys=True
    ).encode()
    encoded = ArtefactExport(
        model=model,
        version=VERSION,
        media_type="application/json",
        description=f"ELMA {kind} performance model",
        content_base64=base64.b64encode(content).decode(),
        state=State.RELEASED,
    )
    return encoded, hashlib.sha256(content).hexdigest()


def device_types() -> tuple[list[DeviceTypeExport], dict[str, str]]:
    """ELMA's two device types (released) and the sha256 of each artefact by model."""
    leg_art, leg_sha = artefact(LEG_MODEL, "leg", leg_blocks())
    brain_art, brain_sha = artefact(BRAIN_MODEL, "brain", brain_blocks())
    leg_template = {
        "performance": {
            "reference": {"ref": f"perf://{LEG_TYPE}/{LEG_MODEL}@{VERSION}", "sha256": leg_sha},
            "blocks": leg_blocks(),
        },
        "control": {
            **leg_control("l1"),
            "blocks": [
                {
                    **b,
                    "network_variables": [
                        {**nv, "connections": []} for nv in b["network_variables"]
                    ],
                }
                for b in leg_control("l1")["blocks"]
            ],
        },
        # the joints and their limits are the type's: every leg made from it has them
        "localisation": {"joints": leg_joints()},
    }
    types = [
        DeviceTypeExport(
            name=LEG_TYPE,
            versions=[
                DeviceTypeVersionExport.model_validate(
                    {
                        "version": VERSION,
                        "state": "released",
                        "label": "ELMA leg node",
                        "description": "Neuron-hosted leg controller: two hip servos and a "
                        "modelled ground-contact sensor",
                        "node_kind": "leg",
                        "template": leg_template,
                    }
                )
            ],
            performance_models=[leg_art],
        ),
        DeviceTypeExport(
            name=BRAIN_TYPE,
            versions=[
                DeviceTypeVersionExport.model_validate(
                    {
                        "version": VERSION,
                        "state": "released",
                        "label": "ELMA brain node",
                        "description": "Head node: walk machine, sequencer and alpha balance",
                        "node_kind": "brain",
                    }
                )
            ],
            performance_models=[brain_art],
        ),
    ]
    return types, {LEG_MODEL: leg_sha, BRAIN_MODEL: brain_sha}


def artefact_contents() -> dict[str, bytes]:
    """Each performance-model artefact's content by ``perf://`` reference, as the registry
    resolves it once seeded: for running ELMA without a database (experiments, benchmarks)."""
    types, _ = device_types()
    return {
        f"perf://{t.name}/{a.model}@{a.version}": base64.b64decode(a.content_base64)
        for t in types
        for a in t.performance_models
    }


def nodes(shas: dict[str, str]) -> list[NodeCreate]:
    head = NodeCreate.model_validate(
        {
            "id": HEAD,
            "neuron_id": NEURON_IDS["head"],
            "name": "ELMA head (brain)",
            "kind": "brain",
            "device_type": BRAIN_TYPE,
            "device_type_version": VERSION,
            "location": {"site": SITE, "x": 0.0, "y": 0.0, "z": 0.0},
            "lom": {
                "performance": {
                    "reference": {
                        "ref": f"perf://{BRAIN_TYPE}/{BRAIN_MODEL}@{VERSION}",
                        "sha256": shas[BRAIN_MODEL],
                    },
                    "blocks": brain_blocks(),
                },
                "control": brain_control(),
                "localisation": {
                    "pose": {"parent": "world"},
                    "representations": [
                        mesh_representation(HEAD, "Chassis: head, body and eight leg brackets"),
                        {
                            "kind": "speech",
                            "language": "en",
                            "text": "ELMA's head: it carries the body and the brackets "
                            "of all six legs.",
                        },
                    ],
                },
            },
        }
    )
    legs = []
    for leg in elma_body.LEGS:
        w, x, y, z = elma_body.hip_quaternion(leg)
        tx, ty, tz = elma_body.hip_translation(leg)
        legs.append(
            NodeCreate.model_validate(
                {
                    "id": leg_id(leg),
                    "neuron_id": NEURON_IDS[leg],
                    "name": f"ELMA leg {leg.upper()}",
                    "kind": "leg",
                    "device_type": LEG_TYPE,
                    "device_type_version": VERSION,
                    "location": {"site": SITE, "x": tx, "y": ty, "z": tz},
                    "lom": {
                        "performance": {
                            "reference": {
                                "ref": f"perf://{LEG_TYPE}/{LEG_MODEL}@{VERSION}",
                                "sha256": shas[LEG_MODEL],
                            },
                            "blocks": leg_blocks(),
                        },
                        "control": leg_control(leg),
                        "localisation": {
                            "pose": {
                                "parent": HEAD,
                                "translation": [tx, ty, tz],
                                "rotation": {"w": w, "x": x, "y": y, "z": z},
                            },
                            "representations": [
                                mesh_representation(leg_id(leg), f"Leg {leg.upper()}"),
                                {
                                    "kind": "speech",
                                    "language": "en",
                                    "text": f"Leg {leg.upper()} of ELMA, "
                                    f"{'left' if leg[0] == 'l' else 'right'} side.",
                                },
                            ],
                            "joints": leg_joints(),
                        },
                    },
                }
            )
        )
    return [head, *legs]
