"""A small building after the chapter's laboratory (its Figure 4-13).

An access node stands in the middle of the lab with five neighbours; the
lab door leads to a corridor, and from there a lift (step-free) or the
stairs reach the floor above.  A telephone, the lab door, the lift and the
exit are static features; two people and an instrument carry tags.
"""

from __future__ import annotations

from typing import Any, Final

from lom.device_types import DeviceTypeExport, DeviceTypeVersionExport
from lom.node import NodeCreate

SITE: Final = "campus"
BUILDING: Final = "cybernetics"
ACCESS: Final = "lab-access"
LIGHT: Final = "lab-light-1"
VERSION: Final = "1.0.0"


def device_types() -> list[DeviceTypeExport]:
    def released(name: str, label: str, kind: str, control: dict[str, Any]) -> DeviceTypeExport:
        return DeviceTypeExport(
            name=name,
            versions=[
                DeviceTypeVersionExport.model_validate(
                    {
                        "version": VERSION,
                        "state": "released",
                        "label": label,
                        "node_kind": kind,
                        "template": {"control": control},
                    }
                )
            ],
        )

    return [
        released("ariadne-access", "ARIADNE access node", "access", _access_control(link=False)),
        released("room-light", "Room light controller", "room-light", _light_control()),
    ]


def _nv(name: str, direction: str, type_: str, description: str, **extra: Any) -> dict[str, Any]:
    return {
        "name": name,
        "direction": direction,
        "type": type_,
        "description": description,
        **extra,
    }


def _access_control(*, link: bool) -> dict[str, Any]:
    lights = [{"node": LIGHT, "nv": "nviLamp"}] if link else []
    return {
        "blocks": [
            {
                "name": "access",
                "label": "Access point",
                "network_variables": [
                    _nv(
                        "nviLights",
                        "in",
                        "SNVT_switch",
                        "Switch the lab lights",
                        connections=lights,
                    ),
                    _nv("nvoVisitors", "out", "SNVT_count", "Tags in this domain", value=2),
                    _nv(
                        "nvoOccupancy",
                        "out",
                        "SNVT_occupancy",
                        "Lab occupancy",
                        value="OC_OCCUPIED",
                    ),
                ],
            },
            {
                "name": "climate",
                "profile": "SFPTtempSensor",
                "profile_number": 1040,
                "network_variables": [
                    _nv("nvoTemp", "out", "SNVT_temp_p", "Lab temperature", value=21.5)
                ],
            },
        ]
    }


def _light_control() -> dict[str, Any]:
    return {
        "blocks": [
            {
                "name": "lamp",
                "profile": "SFPTlampActuator",
                "profile_number": 3040,
                "network_variables": [
                    _nv("nviLamp", "in", "SNVT_switch", "Lamp command"),
                    _nv("nvoLampFb", "out", "SNVT_switch", "Lamp feedback"),
                    _nv("nvoLevel", "out", "SNVT_lev_percent", "Light level"),
                ],
            },
        ]
    }


def _edge(to: str, difficulty: float, kind: str, label: str | None = None) -> dict[str, Any]:
    return {"to": to, "difficulty": difficulty, "kind": kind, "label": label}


def _place(
    node_id: str,
    name: str,
    floor: str,
    room: str,
    xy: tuple[float, float],
    edges: list[dict[str, Any]],
    *,
    kind: str = "place",
    speech: str | None = None,
    features: list[dict[str, Any]] | None = None,
    tags: list[dict[str, Any]] | None = None,
    **extra: Any,
) -> dict[str, Any]:
    lom: dict[str, Any] = {"adjacency": {"edges": edges}}
    if speech:
        lom["localisation"] = {"representations": [{"kind": "speech", "text": speech}]}
    if features:
        lom["static_features"] = {"features": features}
    if tags:
        lom["dynamic_features"] = {"tags": tags}
    return {
        "id": node_id,
        "name": name,
        "kind": kind,
        "location": {
            "site": SITE,
            "building": BUILDING,
            "floor": floor,
            "room": room,
            "x": xy[0],
            "y": xy[1],
            "z": 0.0 if floor == "1" else 3.5,
        },
        "lom": lom,
        **extra,
    }


def nodes() -> list[NodeCreate]:
    access = _place(
        ACCESS,
        "Laboratory access node",
        "1",
        "lab",
        (10.0, 6.0),
        [
            _edge("lab-door", 2.0, "opening", "the lab's main aisle"),
            _edge("lab-bench-west", 1.0, "opening"),
            _edge("lab-bench-east", 1.0, "opening"),
            _edge("lab-office", 3.0, "door", "the office door"),
            _edge("lab-store", 2.5, "door", "the store-room door"),
        ],
        kind="access",
        device_type="ariadne-access",
        device_type_version=VERSION,
        speech="You are in the middle of the distributed systems laboratory. The corridor door "
        "is straight ahead; the office is to your left and the store to your right.",
        tags=[
            {
                "tag": "tag-0001",
                "kind": "person",
                "label": "Visitor with a wheelchair",
                "reader": "reader-lab",
            },
            {
                "tag": "tag-0002",
                "kind": "person",
                "label": "Lab technician",
                "reader": "reader-lab",
            },
        ],
    )
    access["lom"]["control"] = _access_control(link=True)
    light = _place(
        LIGHT,
        "Laboratory lights",
        "1",
        "lab",
        (10.0, 7.0),
        [_edge(ACCESS, 1.0, "opening")],
        kind="room-light",
        device_type="room-light",
        device_type_version=VERSION,
    )
    light["lom"]["control"] = _light_control()
    places = [
        access,
        light,
        _place(
            "lab-door",
            "Laboratory door",
            "1",
            "lab",
            (10.0, 1.0),
            [_edge("corridor-1", 1.0, "door", "the laboratory door")],
            features=[
                {
                    "guid": "urn:lom:cyb:door-lab",
                    "kind": "door",
                    "label": "Laboratory door",
                    "position": [10.0, 0.5, 0.0],
                }
            ],
        ),
        _place("lab-bench-west", "West bench", "1", "lab", (5.0, 6.0), []),
        _place("lab-bench-east", "East bench", "1", "lab", (15.0, 6.0), []),
        _place(
            "lab-office",
            "Lab office",
            "1",
            "office",
            (4.0, 11.0),
            [],
            speech="The lab office. The telephone is on the desk by the window.",
            features=[
                {
                    "guid": "urn:lom:cyb:telephone-1",
                    "kind": "telephone",
                    "label": "Office telephone",
                    "position": [3.0, 12.0, 0.8],
                }
            ],
        ),
        _place(
            "lab-store",
            "Store room",
            "1",
            "store",
            (16.0, 11.0),
            [],
            tags=[
                {
                    "tag": "tag-1001",
                    "kind": "equipment",
                    "label": "Oscilloscope",
                    "reader": "reader-store",
                }
            ],
        ),
        _place(
            "corridor-1",
            "First-floor corridor",
            "1",
            "corridor",
            (10.0, -3.0),
            [
                _edge("lift-1", 4.0, "corridor", "the corridor, towards the lift"),
                _edge("stairs-1", 3.0, "corridor", "the corridor, towards the stairs"),
            ],
            features=[
                {
                    "guid": "urn:lom:cyb:exit-1",
                    "kind": "exit",
                    "label": "Main exit",
                    "position": [0.0, -3.0, 0.0],
                }
            ],
        ),
        _place(
            "lift-1",
            "Lift, first floor",
            "1",
            "lift",
            (18.0, -3.0),
            [_edge("landing-2", 6.0, "lift", "the lift to the second floor")],
            features=[
                {
                    "guid": "urn:lom:cyb:lift-1",
                    "kind": "lift",
                    "label": "Lift",
                    "position": [18.5, -3.0, 0.0],
                }
            ],
        ),
        _place(
            "stairs-1",
            "Stairs, first floor",
            "1",
            "stairs",
            (2.0, -3.0),
            [_edge("landing-2", 5.0, "stairs", "the stairs up to the second floor")],
        ),
        _place(
            "landing-2",
            "Second-floor landing",
            "2",
            "landing",
            (10.0, -3.0),
            [_edge("seminar-room", 2.0, "door", "the seminar room door")],
        ),
        _place("seminar-room", "Seminar room", "2", "seminar", (10.0, 4.0), []),
    ]
    return [NodeCreate.model_validate(p) for p in places]
