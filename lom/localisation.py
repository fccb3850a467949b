"""Localisation model: the node's physical surroundings and where it stands.

Representations serve different audiences: a 3D mesh for viewers, a floor
plan for robots and maps, a spoken description for people.  The node's pose
places its frame relative to a parent frame (another node, or a named frame
such as ``site``); a mesh's own pose is relative to the node's frame.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, model_validator

from lom.types import Finite, Identifier, Label, LongText, Model, ShortText, Slug, Vec3

QUATERNION_NORM_TOL = 1e-3
"""How far from 1 a rotation's norm may be; within it the quaternion is renormalised."""

Units = Literal["m", "cm", "mm", "in", "ft"]


class Quaternion(Model):
    """Unit rotation quaternion; ``w`` is the scalar part."""

    w: Finite = 1.0
    x: Finite = 0.0
    y: Finite = 0.0
    z: Finite = 0.0

    @model_validator(mode="after")
    def _unit(self) -> Quaternion:
        norm = math.hypot(self.w, self.x, self.y, self.z)  # no overflow for huge parts
        if abs(norm - 1.0) > QUATERNION_NORM_TOL:
            raise ValueError(f"rotation must be a unit quaternion (norm is {norm:.6g})")
        self.w, self.x, self.y, self.z = (c / norm for c in (self.w, self.x, self.y, self.z))
        return self


class Pose(Model):
    """A frame: translation (metres) and rotation relative to ``parent``."""

    parent: Annotated[
        ShortText | None,
        Field(description="Parent frame: a node id or a named frame; None for the world"),
    ] = None
    translation: Vec3 = (0.0, 0.0, 0.0)
    rotation: Quaternion = Field(default_factory=Quaternion)


class MeshRepresentation(Model):
    kind: Literal["mesh"] = "mesh"
    uri: Annotated[
        str,
        Field(
            min_length=1,
            max_length=2000,
            description="Where the mesh is: a node's file as nodes/{id}/files/{index}, relative "
            "to the API's root (what the server poses scenes from), or any URL",
            examples=["nodes/elma-leg-l1/files/2"],
        ),
    ]
    media_type: Annotated[str, Field(max_length=100)] = "model/gltf-binary"
    units: Units = "m"
    pose: Pose = Field(default_factory=Pose)
    label: Label | None = None


class FloorPlanRepresentation(Model):
    kind: Literal["floor_plan"] = "floor_plan"
    uri: Annotated[str, Field(min_length=1, max_length=2000)]
    media_type: Annotated[str, Field(max_length=100)] = "image/png"
    floor: ShortText | None = None
    metres_per_pixel: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 0.01
    origin: Annotated[
        tuple[Finite, Finite], Field(description="Pixel at the node frame's origin")
    ] = (0.0, 0.0)
    label: Label | None = None


class SpeechRepresentation(Model):
    kind: Literal["speech"] = "speech"
    text: Annotated[LongText, Field(min_length=1)]
    language: Annotated[str, Field(pattern=r"^[a-z]{2,3}(-[A-Za-z0-9]{2,8})*$")] = "en"


Representation = Annotated[
    MeshRepresentation | FloorPlanRepresentation | SpeechRepresentation,
    Field(discriminator="kind"),
]


class Joint(Model):
    """A revolute joint after the node's frame: a turn about one of the frame's axes.

    Joints apply in order, each about the frame the previous ones left, so an
    ELMA leg is ``pose @ Rz(alpha) @ Ry(beta)``.  ``variable`` names the output
    network variable (SNVT_angle_deg) that reports the joint's angle.
    """

    name: Slug
    axis: Literal["x", "y", "z"]
    min_deg: Annotated[float, Field(ge=-360, le=360, allow_inf_nan=False)]
    max_deg: Annotated[float, Field(ge=-360, le=360, allow_inf_nan=False)]
    neutral_deg: Annotated[float, Field(ge=-360, le=360, allow_inf_nan=False)] = 0.0
    variable: Annotated[
        Identifier | None, Field(description="Output network variable giving the angle")
    ] = None
    label: Label | None = None

    @model_validator(mode="after")
    def _ordered(self) -> Joint:
        if not self.min_deg <= self.neutral_deg <= self.max_deg:
            raise ValueError("min_deg <= neutral_deg <= max_deg must hold")
        return self


MAX_JOINTS = 8


class LocalisationModel(Model):
    representations: Annotated[list[Representation], Field(max_length=64)] = Field(
        default_factory=list
    )
    pose: Annotated[Pose | None, Field(description="Current pose; the simulation moves it")] = None
    joints: Annotated[
        list[Joint],
        Field(max_length=MAX_JOINTS, description="Revolute joints after the pose, in order"),
    ] = Field(default_factory=list)

    @model_validator(mode="after")
    def _unique_joints(self) -> LocalisationModel:
        names = [j.name for j in self.joints]
        if len(names) != len(set(names)):
            raise ValueError("joint names must be unique")
        return self
