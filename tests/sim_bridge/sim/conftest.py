"""ELMA as the seed builds it, resolved without a database: the registry's artefacts by ref."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import pytest

from sim_bridge import elma
from sim_bridge.sim.run import NodeSpec, RunConfig, Simulation
from sim_bridge.specs import node_specs


def artefacts(edit: Callable[[dict[str, Any]], None] | None = None) -> dict[str, bytes]:
    """Content by ``perf://`` reference, as the registry would resolve it, edited if asked."""
    out = elma.artefact_contents()
    if edit is not None:
        for ref, content in out.items():
            document = json.loads(content)
            edit(document)
            out[ref] = json.dumps(document).encode()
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
