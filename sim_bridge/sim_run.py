"""A simulation run in the memory of the process that leads it, and its saved state.

The leader steps ``sim`` on worker threads under ``lock``; the event loop
reads it between chunks.  :meth:`SimRun.checkpoint` is the whole run as a
successor needs it: the model (versioned plain data, with only its last
``RECENT_S`` of packets) and where its pose samples and bandwidth windows stand.
"""

from __future__ import annotations

import asyncio
import bisect
import logging
import random
import threading
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from sqlalchemy.orm import object_session

from lom.errors import LomError
from lom.sims import BandwidthPublic, LegPublic, RunState, SimCreate, SimPublic
from sim_bridge import checkpoint
from sim_bridge.sim import bandwidth, codec
from sim_bridge.sim.codec import Scalar
from sim_bridge.sim.fieldbus import Channel
from sim_bridge.sim.run import NodeSpec, RunConfig, Simulation
from sim_bridge.specs import robot_specs
from storage import orm

log = logging.getLogger(__name__)

RECENT_S = 10.0
"""The window of a run's state's bandwidth figures, and of the packets a saved state keeps."""


@dataclass(slots=True)
class SimRun:
    id: str
    n: int
    robot: str
    request: SimCreate
    sim: Simulation
    log_offset_s: float
    created_at: datetime
    state: RunState = "created"
    speed: float | None = 1.0
    error: str | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)
    persisted: list[Scalar | None] = field(default_factory=list)
    samples: list[tuple[float, str, dict[str, float]]] = field(default_factory=list)
    inbox: deque[tuple[str, str, Any]] = field(default_factory=deque)
    """Inputs written from outside (REST, MQTT) waiting for the model's next step."""
    pose_next: int = 0
    pruned_at: float = 0.0
    window_start: int = 0
    log_seen: int = 0
    sampled_to: float = -1.0
    """The pose-log time of the last sample taken."""
    wall0: float = 0.0
    sim0: float = 0.0
    saved_at: float = -1e9
    """When (monotonic) the run's state was last saved."""
    guard: asyncio.Lock = field(default_factory=asyncio.Lock)
    """Held by a step in progress, so stopping waits for it."""

    def public(self) -> SimPublic:
        with self.lock:
            return self.public_under_lock()

    def public_under_lock(self) -> SimPublic:
        """:meth:`public` for a caller that holds ``lock`` already."""
        sim, req = self.sim, self.request
        # the last ten simulated seconds: a report since t = 0 grows with the run
        recent = max(0.0, sim.now - RECENT_S)
        report = bandwidth.report(sim.bus, RECENT_S, since_s=recent) if sim.clock.tick else None
        return SimPublic(
            id=self.id,
            robot=self.robot,
            controller=req.controller,
            gait=req.gait,
            profile=req.profile,
            seed=req.seed,
            tick_s=req.tick_s,
            packet_bits=req.packet_bits,
            state=self.state,
            speed="max" if self.speed is None else self.speed,
            sim_time_s=sim.now,
            ticks=sim.clock.tick,
            log_offset_s=self.log_offset_s,
            nodes=sorted({v.node for v in sim.bus.variables}),
            legs=self.legs_under_lock(),
            bandwidth=BandwidthPublic(
                window_s=RECENT_S,
                packets_per_s=report.total.packets_per_s if report else 0.0,
                utilisation_pct=report.total.utilisation_pct if report else 0.0,
                peak_pct=report.peak_pct if report else 0.0,
            ),
            created_at=self.created_at,
            error=self.error,
        )

    def legs_under_lock(self) -> list[LegPublic]:
        """Each leg's joints, contact, state and foot (the caller holds ``lock``)."""
        out = []
        for leg in self.sim.legs:
            alpha, beta = leg.alpha.position, leg.beta.position
            out.append(
                LegPublic(
                    node=leg.node,
                    leg=leg.leg,
                    alpha=alpha,
                    beta=beta,
                    contact=leg.contact,
                    state=leg.state,
                    foot=list(leg.foot(alpha, beta)),
                )
            )
        return out

    def apply_inbox(self) -> None:
        """Hand the inputs written since the last step to the model (under ``lock``)."""
        bus = self.sim.bus
        while self.inbox:
            node, name, value = self.inbox.popleft()
            bus.write(node, name, codec.to_scalar(bus.variables[bus.index(node, name)].type, value))

    def checkpoint(self) -> bytes:
        """The run's whole state, for a successor (under ``lock``): the model with its last
        ``RECENT_S`` of packets, and where its pose samples and bandwidth windows stand, in
        :mod:`sim_bridge.checkpoint`'s versioned format."""
        bus = self.sim.bus
        keep = bisect.bisect_left(bus.log_ticks, bus.clock.tick - round(RECENT_S / bus.clock.dt))
        extra = {
            "pose_next": self.pose_next,
            "pruned_at": self.pruned_at,
            "window_start": self.window_start,
            "log_seen": max(0, self.log_seen - keep),
            "sampled_to": self.sampled_to,
        }
        return checkpoint.dumps(self.sim, extra, packets_from=keep)

    @classmethod
    def fresh(
        cls,
        request: SimCreate,
        specs: list[NodeSpec],
        *,
        log_offset_s: float,
        created_at: datetime,
        id: str = "",
        n: int = 0,
    ) -> SimRun:
        """A run at power-up, as :class:`lom.sims.SimCreate` asks for it: standing with its
        legs centred, whatever its nodes' variables held."""
        run = cls(
            id=id,
            n=n,
            robot=request.robot,
            request=request,
            sim=fresh_simulation(request, specs),
            log_offset_s=log_offset_s,
            created_at=created_at,
        )
        run.persisted = [None] * len(run.sim.bus.variables)  # the first frame writes them all
        return run

    @classmethod
    def restored(cls, row: orm.SimRunRow) -> SimRun:
        """The run as its last saved state left it.  A state this server cannot read (a
        pickle of an older server's) is dropped with a warning: the run starts again from
        its request and its robot's models, at t = 0."""
        assert row.checkpoint is not None
        request = SimCreate.model_validate(row.request)
        try:
            document = checkpoint.loads(row.checkpoint)
            sim = checkpoint.simulation(document)
            extra = document["extra"]
            state = {
                "pose_next": int(extra["pose_next"]),
                "pruned_at": float(extra["pruned_at"]),
                "window_start": int(extra["window_start"]),
                "log_seen": int(extra["log_seen"]),
                "sampled_to": float(extra["sampled_to"]),
            }
        except (checkpoint.Unreadable, KeyError, TypeError, ValueError) as exc:
            session = object_session(row)
            assert session is not None
            log.warning("%s's saved state is dropped, the run starts again: %s", row.id, exc)
            sim = fresh_simulation(request, robot_specs(session, row.robot))
            # this run's own samples start at its offset; earlier runs' stay
            state = {"sampled_to": row.log_offset_s - 0.5}
        run = cls(
            id=row.id,
            n=row.n,
            robot=row.robot,
            request=request,
            sim=sim,
            log_offset_s=row.log_offset_s,
            created_at=row.created_at,
            state=row.state,  # type: ignore[arg-type]
            speed=row.speed,
            **state,  # type: ignore[arg-type]
        )
        run.persisted = [None] * len(sim.bus.variables)  # the first frame writes them all
        return run


def run_config(request: SimCreate) -> RunConfig:
    """The model's configuration a request asks for."""
    return RunConfig(
        controller=request.controller,
        gait=request.gait,
        profile=request.profile,
        seed=request.seed,
        tick_s=request.tick_s,
        channel=Channel(packet_bits=request.packet_bits, ack_bits=request.packet_bits),
    )


def fresh_simulation(request: SimCreate, specs: list[NodeSpec]) -> Simulation:
    """A server's run at t = 0: seeded by the request, without a record (a run in the server
    may go on for days, and it keeps a pose log instead)."""
    return Simulation(run_config(request), specs, random.Random(request.seed), record=False)


def bandwidth_report(run: SimRun, window_s: float, since_s: float) -> dict[str, Any]:
    with run.lock:
        found = bandwidth.report(run.sim.bus, window_s, since_s)
    return {
        "seconds": found.seconds,
        "window_s": found.window_s,
        "total": usage(found.total),
        "peak_pct": found.peak_pct,
        "windows": [
            {
                "start_s": w.start_s,
                "packets": w.packets,
                "bits": w.bits,
                "utilisation_pct": w.utilisation_pct,
            }
            for w in found.windows
        ],
        "by_node": {k: usage(u) for k, u in found.by_node.items()},
        "by_variable": {k: usage(u) for k, u in found.by_variable.items()},
    }


def usage(u: bandwidth.Usage) -> dict[str, Any]:
    return {
        "packets": u.packets,
        "bits": u.bits,
        "packets_per_s": u.packets_per_s,
        "utilisation_pct": u.utilisation_pct,
    }


class SimulationError(Exception):
    """A run's model raised while stepping; carries the run, so only it fails."""

    def __init__(self, run: SimRun, cause: Exception) -> None:
        super().__init__(f"the simulation stopped at t={run.sim.now:.2f} s: {cause!r}")
        self.run = run


@contextmanager
def failing(run: SimRun) -> Iterator[None]:
    """A domain or arithmetic error inside a model becomes that run's SimulationError."""
    try:
        yield
    except (LomError, ArithmeticError, ValueError, IndexError, KeyError) as exc:
        raise SimulationError(run, exc) from exc
