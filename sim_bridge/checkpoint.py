"""A simulation's saved state as versioned plain data: JSON, compressed, never code.

A checkpoint is one JSON object with a ``"format"`` number.  It holds what a
run is built from (its config and its nodes' control and performance models)
and what stepping has changed since (``Simulation.to_state``), plus the
caller's own fields.  Reading rebuilds the run from the first part and lays
the second over it, so a class may change as long as its state's spelling
does not; when the spelling changes, ``FORMAT`` goes up and ``MIGRATIONS``
gets the function that brings the previous format's data forward.  Nothing
read here can run code: a row written by anyone with access to the database
is at worst refused.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable
from typing import Any

import orjson
from pydantic import ValidationError

from lom.control import ControlModel
from lom.errors import LomError
from lom.performance import PerformanceBlock
from sim_bridge.sim.fieldbus import Channel
from sim_bridge.sim.run import NodeSpec, RunConfig, Simulation

FORMAT = 1
"""The format written; older ones are read through ``MIGRATIONS``."""
MAX_BYTES = 256 * 1024 * 1024
"""The most a checkpoint inflates to: a hostile row cannot take the memory."""

State = dict[str, Any]
MIGRATIONS: dict[int, Callable[[State], State]] = {}
"""Format ``n`` to ``n + 1``, one function each: none yet, format 1 is the first."""


class Unreadable(ValueError):
    """Not a checkpoint of a format this server reads (a pickle of older servers, say)."""


def dumps(sim: Simulation, extra: State | None = None, *, packets_from: int = 0) -> bytes:
    """The run's whole state in the current format, with ``extra`` (plain data) beside it;
    the packet log from entry ``packets_from`` on."""
    state = sim.to_state()
    bus = state["bus"]
    for key in ("log_ticks", "log_variables", "log_acks"):
        bus[key] = bus[key][packets_from:]
    document: State = {
        "format": FORMAT,
        "config": config_state(sim.config),
        "skip_quiet": sim.skip_quiet,
        "nodes": [node_state(node) for node in sim.nodes],
        "sim": state,
        "extra": extra or {},
    }
    return zlib.compress(orjson.dumps(document), 1)


def loads(raw: bytes) -> State:
    """The document of a checkpoint, brought forward to the current format; Unreadable if it
    is not one."""
    inflater = zlib.decompressobj()
    try:
        text = inflater.decompress(raw, MAX_BYTES)
    except zlib.error as exc:
        raise Unreadable(f"not a compressed checkpoint: {exc}") from exc
    if inflater.unconsumed_tail:
        raise Unreadable(f"a checkpoint inflates past {MAX_BYTES} bytes")
    try:
        document = orjson.loads(text)
    except orjson.JSONDecodeError as exc:
        raise Unreadable(f"not a JSON checkpoint: {exc}") from exc
    if not isinstance(document, dict) or not isinstance(document.get("format"), int):
        raise Unreadable("a checkpoint is a JSON object with a format number")
    return migrate(document)


def migrate(document: State) -> State:
    """Bring a document of an older format forward, one format at a time."""
    version = document["format"]
    if version > FORMAT or (version < FORMAT and version not in MIGRATIONS):
        raise Unreadable(f"checkpoint format {version}; this server reads 1 to {FORMAT}")
    while version < FORMAT:
        document = MIGRATIONS[version](document)
        version += 1
        document["format"] = version
    return document


def simulation(document: State) -> Simulation:
    """The run a (current-format) document describes, as it stood when it was saved."""
    try:
        config = RunConfig(
            **{k: v for k, v in document["config"].items() if k != "channel"},
            channel=Channel(**document["config"]["channel"]),
        )
        nodes = [
            NodeSpec(
                node["id"],
                node["leg"],
                ControlModel.model_validate(node["control"]),
                [PerformanceBlock.model_validate(b) for b in node["blocks"]],
            )
            for node in document["nodes"]
        ]
        saved = document["sim"]
        sim = Simulation(
            config,
            nodes,
            skip_quiet=bool(document["skip_quiet"]),
            record=saved["record"] is not None,
        )
        sim.from_state(saved)
    except (KeyError, TypeError, ValueError, ValidationError, LomError) as exc:
        raise Unreadable(f"the checkpoint does not describe a run: {exc!r}") from exc
    return sim


def config_state(config: RunConfig) -> State:
    channel = config.channel
    return {
        "controller": config.controller,
        "gait": config.gait,
        "profile": config.profile,
        "seed": config.seed,
        "tick_s": config.tick_s,
        "channel": {
            "bit_rate": channel.bit_rate,
            "packet_bits": channel.packet_bits,
            "ack_bits": channel.ack_bits,
        },
    }


def node_state(node: NodeSpec) -> State:
    return {
        "id": node.id,
        "leg": node.leg,
        "control": node.control.model_dump(mode="json"),
        "blocks": [block.model_dump(mode="json") for block in node.blocks],
    }
