"""The Local Object Model of one node: six models under one roof."""

from __future__ import annotations

from typing import Final

from pydantic import Field

from lom.adjacency import AdjacencyModel
from lom.control import ControlModel
from lom.features import DynamicFeatureModel, StaticFeatureModel
from lom.localisation import LocalisationModel
from lom.performance import PerformanceModel
from lom.types import Model

MODEL_PATHS: Final[dict[str, str]] = {
    "performance": "performance",
    "control": "control",
    "localisation": "localisation",
    "static-features": "static_features",
    "dynamic-features": "dynamic_features",
    "adjacency": "adjacency",
}
"""URL segment of each model -> its key in the LOM document."""

MODEL_TYPES: Final[dict[str, type[Model]]] = {
    "performance": PerformanceModel,
    "control": ControlModel,
    "localisation": LocalisationModel,
    "static_features": StaticFeatureModel,
    "dynamic_features": DynamicFeatureModel,
    "adjacency": AdjacencyModel,
}


class LocalObjectModel(Model):
    """Every model defaults to empty, so a plain graph (adjacency only) is a valid LOM."""

    performance: PerformanceModel = Field(default_factory=PerformanceModel)
    control: ControlModel = Field(default_factory=ControlModel)
    localisation: LocalisationModel = Field(default_factory=LocalisationModel)
    static_features: StaticFeatureModel = Field(default_factory=StaticFeatureModel)
    dynamic_features: DynamicFeatureModel = Field(default_factory=DynamicFeatureModel)
    adjacency: AdjacencyModel = Field(default_factory=AdjacencyModel)


class LomTemplate(Model):
    """What a device type gives every node made from it.

    Features and adjacency belong to where a node is installed, not to its
    type, so a template has none: a guid in a template would collide on the
    second node made from it.
    """

    performance: PerformanceModel = Field(default_factory=PerformanceModel)
    control: ControlModel = Field(default_factory=ControlModel)
    localisation: LocalisationModel = Field(default_factory=LocalisationModel)
