"""ELMA as the seed builds it, resolved without a database: the registry's artefacts by ref."""

from __future__ import annotations

import base64
import json
from collections.abc import Callable
from typing import Any

import pytest

from sim_bridge import elma
from sim_bridge.sim.run import NodeSpec, RunConfig, Simulation
from sim_bridge.specs import node_specs


def artefacts(edit: Callable[[dict[str, Any]], None] | None = None) -> dict[str, bytes]:
    """Content by ``perf://`` reference, as the registry would resolve it."""
    types, _ = elma.device_types()
    out = {}
    for t in types:
        for a in t.performance_models:
            content = base64.b64decode(a.content_base64)
            if edit is not None:
                document = json.loads(content)
                edit(document)
                content = json.dumps(document).encode()
            out[f"perf://{t.name}/{a.model}@{a.version}"] = content
    return out


def specs(edit: Callable[[dict[str, Any]], None] | None = None) -> list[NodeSpec]:
    _, shas = elma.device_types()
    found = artefacts(edit)
    members = [(n.id, n.kind, n.lom) for n in elma.nodes(shas)]
    return node_specs(members, found.__getitem__)


@pytest.fixture(scope="session")
def elma_specs() -> list[NodeSpec]:
    return specs()


def run(nodes: list[NodeSpec], seconds: float, **config: Any) -> Simulation:
    sim = Simulation(RunConfig(**config), nodes)
    sim.run_for(seconds)
    return sim
