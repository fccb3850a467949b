"""The bridge: simulation runs inside the server, persisted into the robot's LOM as they go.

A run is built from the robot's stored nodes: each node's behaviour is what
its performance-model reference resolves to in the registry.  While it runs,
a driver on the event loop wakes ``sim_persist_hz`` times a wall second.  On
a worker thread it steps the simulation up to where the real-time factor
says it should be.  In one transaction it then writes every changed network
variable into the nodes' control models (so the legs' localisation models,
whose joints read those variables, pose the scene) and appends the legs'
angles to the robot's pose log.  The frame goes to the run's stream
subscribers.  The model itself never reads the wall clock; only this driver
does, to pace it.

A run starts at power-up, standing with its legs centred, whatever its
nodes' variables held; the first frame writes every simulated variable, so
a lesion is set on a run once it exists.  A run's t = 0 falls at
``log_offset_s`` on the robot's pose log, just after whatever the log held
when the run was made, so successive runs never overlap in an animation.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import random
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import anyio
from anyio import to_thread
from sqlalchemy.exc import OperationalError

from lom.errors import Conflict, LomError, NotFound
from lom.sims import BandwidthPublic, LegPublic, RunState, SimCreate, SimPublic
from sim_bridge.sim import bandwidth, codec
from sim_bridge.sim.codec import Scalar
from sim_bridge.sim.run import RunConfig, Simulation
from sim_bridge.specs import robot_specs
from storage import live, pose_log
from storage.config import Settings
from storage.db import Database
from storage.types import utcnow

log = logging.getLogger(__name__)

CATCH_UP_S = 5.0
"""The most simulated time one frame steps: a run that fell behind does not stall the server."""
MAX_SPEED_BUDGET = 0.5
"""At speed max, the share of each frame's wall time spent stepping."""
QUEUE_FRAMES = 256
"""Frames a stream subscriber may lag before its oldest are dropped."""
PRUNE_EVERY_S = 60.0


@dataclass(slots=True)
class SimRun:
    id: str
    robot: str
    request: SimCreate
    sim: Simulation
    log_offset_s: float
    created_at: Any
    state: RunState = "created"
    speed: float | None = 1.0
    error: str | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)
    subscribers: set[asyncio.Queue[dict[str, Any]]] = field(default_factory=set)
    persisted: list[Scalar | None] = field(default_factory=list)
    samples: list[tuple[float, str, dict[str, float]]] = field(default_factory=list)
    pose_next: int = 0
    pruned_at: float = 0.0
    window_start: int = 0
    log_seen: int = 0
    sequence: itertools.count[int] = field(default_factory=itertools.count)

    def public(self) -> SimPublic:
        with self.lock:
            return self._public()

    def _public(self) -> SimPublic:
        sim, req = self.sim, self.request
        report = bandwidth.report(sim.bus, 1.0) if sim.clock.tick else None
        return SimPublic(
            id=self.id,
            robot=self.robot,
            controller=req.controller,
            gait=req.gait,
            profile=req.profile,
            seed=req.seed,
            tick_s=req.tick_s,
            state=self.state,
            speed="max" if self.speed is None else self.speed,
            sim_time_s=sim.now,
            ticks=sim.clock.tick,
            log_offset_s=self.log_offset_s,
            legs=self._legs(),
            bandwidth=BandwidthPublic(
                window_s=1.0,
                packets_per_s=report.total.packets_per_s if report else 0.0,
                utilisation_pct=report.total.utilisation_pct if report else 0.0,
                peak_pct=report.peak_pct if report else 0.0,
            ),
            created_at=self.created_at,
            error=self.error,
        )

    def _legs(self) -> list[LegPublic]:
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


class Runs:
    """Every run of this process, and the drivers of those running."""

    def __init__(self, database: Database, settings: Settings) -> None:
        self.database = database
        self.settings = settings
        self.runs: dict[str, SimRun] = {}
        self._tasks: dict[str, asyncio.Task[None]] = {}
        self._ids = itertools.count(1)

    # -- life cycle ------------------------------------------------------------------------

    def create(self, request: SimCreate) -> SimRun:
        live_runs = [r for r in self.runs.values() if r.state not in ("stopped", "failed")]
        if len(live_runs) >= self.settings.sim_max_runs:
            raise Conflict(
                f"{len(live_runs)} runs exist already, the most this server keeps "
                f"(LOM_SIM_MAX_RUNS); stop or delete one first",
                loc=("robot",),
            )
        config = RunConfig(
            controller=request.controller,
            gait=request.gait,
            profile=request.profile,
            seed=request.seed,
            tick_s=request.tick_s,
        )
        config.check()
        with self.database.read() as session:
            specs = robot_specs(session, request.robot)
            last = pose_log.last_t(session, request.robot)
        # no record: a run in the server may go on for days, and it persists a pose log
        sim = Simulation(config, specs, random.Random(request.seed), record=False)
        run = SimRun(
            id=f"sim-{next(self._ids)}",
            robot=request.robot,
            request=request,
            sim=sim,
            log_offset_s=0.0 if last is None else float(last) + 1.0,
            created_at=utcnow(),
        )
        run.persisted = [None] * len(sim.bus.variables)  # the first frame writes them all
        self.runs[run.id] = run
        return run

    def get(self, run_id: str) -> SimRun:
        run = self.runs.get(run_id)
        if run is None:
            raise NotFound(f"no simulation run {run_id!r}", loc=("id",))
        return run

    def start(self, run_id: str, speed: float | None) -> SimRun:
        run = self._live(run_id)
        run.speed = speed
        if run.state != "running":
            run.state = "running"
            self._tasks[run.id] = asyncio.get_running_loop().create_task(self._drive(run))
            self._announce(run)
        return run

    async def pause(self, run_id: str) -> SimRun:
        run = self._live(run_id)
        if run.state == "running":
            run.state = "paused"
            await self._join(run)
            self._announce(run)
        return run

    async def stop(self, run_id: str) -> SimRun:
        run = self.get(run_id)
        if run.state not in ("stopped", "failed"):
            run.state = "stopped"
            await self._join(run)
            self._announce(run)
        return run

    async def delete(self, run_id: str) -> None:
        await self.stop(run_id)
        self.runs.pop(run_id, None)

    async def step(self, run_id: str, ticks: int) -> SimRun:
        """Advance a run that is not running by ``ticks``, and persist where it ends."""
        run = self._live(run_id)
        if run.state == "running":
            raise Conflict(f"{run_id} is running; pause it to step it", loc=("id",))
        frame = await to_thread.run_sync(self._advance, run, ticks)
        self._publish(run, frame)
        if run.state == "created":
            run.state = "paused"
        return run

    async def aclose(self) -> None:
        for run in list(self.runs.values()):
            if run.state == "running":
                run.state = "stopped"
                await self._join(run)

    def write_input(self, node_id: str, name: str, value: Any) -> None:
        """An input written over REST reaches every run whose robot the node belongs to."""
        for run in self.runs.values():
            if run.state in ("stopped", "failed"):
                continue
            bus = run.sim.bus
            try:
                index = bus.index(node_id, name)
            except NotFound:
                continue
            scalar = codec.to_scalar(bus.variables[index].type, value)
            with run.lock:
                bus.write(node_id, name, scalar)

    def subscribe(self, run_id: str) -> asyncio.Queue[dict[str, Any]]:
        run = self.get(run_id)
        queue: asyncio.Queue[dict[str, Any]] = asyncio.Queue(QUEUE_FRAMES)
        run.subscribers.add(queue)
        return queue

    def unsubscribe(self, run_id: str, queue: asyncio.Queue[dict[str, Any]]) -> None:
        run = self.runs.get(run_id)
        if run is not None:
            run.subscribers.discard(queue)

    # -- the driver ------------------------------------------------------------------------

    def _live(self, run_id: str) -> SimRun:
        run = self.get(run_id)
        if run.state in ("stopped", "failed"):
            raise Conflict(f"{run_id} has {run.state}; create a new run", loc=("id",))
        return run

    async def _join(self, run: SimRun) -> None:
        task = self._tasks.pop(run.id, None)
        if task is not None:
            await task

    async def _drive(self, run: SimRun) -> None:
        period = 1.0 / self.settings.sim_persist_hz
        wall0, sim0 = time.monotonic(), run.sim.now
        next_at = wall0
        while run.state == "running":
            if run.speed is None:
                frame = await to_thread.run_sync(self._advance_for, run, period * MAX_SPEED_BUDGET)
            else:
                target = sim0 + (time.monotonic() - wall0) * run.speed
                ticks = round((target - run.sim.now) / run.sim.clock.dt)
                ticks = min(ticks, round(CATCH_UP_S / run.sim.clock.dt))
                frame = await to_thread.run_sync(self._advance, run, max(ticks, 0))
            if frame is None:
                return  # failed: _advance said why
            self._publish(run, frame)
            next_at += period
            delay = next_at - time.monotonic()
            if delay < -1.0:  # far behind (a slow disk, a busy machine): do not try to catch up
                next_at, wall0, sim0 = time.monotonic(), time.monotonic(), run.sim.now
                delay = 0.0
            await anyio.sleep(max(0.0, delay))

    def _advance_for(self, run: SimRun, budget_s: float) -> dict[str, Any] | None:
        """As many ticks as fit in ``budget_s`` of wall time, then one persisted frame."""
        deadline = time.perf_counter() + budget_s
        ticks = 0
        while time.perf_counter() < deadline:
            ticks += self._step_and_sample(run, 200)
        return self._persist(run, ticks)

    def _advance(self, run: SimRun, ticks: int) -> dict[str, Any] | None:
        done = 0
        while done < ticks:
            done += self._step_and_sample(run, min(ticks - done, 2000))
        return self._persist(run, done)

    def _step_and_sample(self, run: SimRun, ticks: int) -> int:
        """Step up to ``ticks``, stopping at each pose-sample time to take the legs' angles."""
        sim = run.sim
        every = max(1, round(1.0 / (self.settings.sim_persist_hz * sim.clock.dt)))
        with run.lock:
            left = ticks
            while left > 0:
                if run.pose_next <= sim.clock.tick:
                    self._sample(run)
                    run.pose_next = sim.clock.tick + every
                chunk = min(left, run.pose_next - sim.clock.tick)
                sim.step(chunk)
                left -= chunk
        return ticks

    def _sample(self, run: SimRun) -> None:
        t = run.log_offset_s + run.sim.now
        for leg in run.sim.legs:
            joints = {"alpha": round(leg.alpha.position, 4), "beta": round(leg.beta.position, 4)}
            run.samples.append((t, leg.node, joints))

    def _persist(self, run: SimRun, ticks: int) -> dict[str, Any] | None:
        """One transaction: the changed variables and the pose samples; then the frame."""
        with run.lock:
            sim = run.sim
            bus = sim.bus
            changed: dict[str, dict[str, Any]] = {}
            marks = []
            for i, (v, value) in enumerate(zip(bus.variables, bus.values, strict=True)):
                if v.simulated and value != run.persisted[i]:
                    changed.setdefault(v.node, {})[v.name] = codec.to_json(v.type, value)
                    marks.append((i, value))
            samples, run.samples = run.samples, []
            prune_before = None
            if sim.now - run.pruned_at >= PRUNE_EVERY_S:
                run.pruned_at = sim.now
                prune_before = run.log_offset_s + sim.now - self.settings.sim_pose_retention_s
            frame = self._frame(run, changed)
        try:
            with self.database.write() as session:
                live.write_values(session, changed, utcnow())
                pose_log.append(session, run.robot, samples)
                if prune_before is not None:
                    pose_log.prune(session, run.robot, prune_before)
        except OperationalError as exc:
            # the database is busy or gone for now: keep the values for the next frame
            log.warning("simulation %s could not persist: %s", run.id, exc)
            with run.lock:
                run.samples[:0] = samples
            return frame
        except LomError as exc:  # a node of the robot was deleted or rewired under the run
            run.state, run.error = "failed", exc.message
            log.warning("simulation %s failed: %s", run.id, exc.message)
            self._announce(run)
            return None
        for i, value in marks:
            run.persisted[i] = value
        return frame

    def _frame(self, run: SimRun, changed: dict[str, dict[str, Any]]) -> dict[str, Any]:
        """What the stream sends for this frame: poses, changed values, a finished window."""
        sim = run.sim
        frame: dict[str, Any] = {
            "pose": {
                "t": sim.now,
                "log_t": run.log_offset_s + sim.now,
                "legs": [leg.model_dump(mode="json") for leg in run._legs()],
            }
        }
        if changed:
            frame["nv"] = {"t": sim.now, "values": changed}
        window = round(1.0 / sim.clock.dt)
        if sim.clock.tick - run.window_start >= window:
            ticks = sim.bus.log_ticks
            end = run.window_start + window
            seen = run.log_seen
            while seen < len(ticks) and ticks[seen] < end:
                seen += 1
            packets = seen - run.log_seen
            bits = packets * sim.bus.channel.packet_bits
            frame["bandwidth"] = {
                "t": end * sim.clock.dt,
                "window_s": 1.0,
                "packets": packets,
                "utilisation_pct": 100.0 * bits / sim.bus.channel.bit_rate,
            }
            run.window_start, run.log_seen = end, seen
        return frame

    def _publish(self, run: SimRun, frame: dict[str, Any] | None) -> None:
        if frame is None:
            return
        for kind in ("pose", "nv", "bandwidth"):
            if kind in frame:
                self._send(run, {"event": kind, "id": next(run.sequence), "data": frame[kind]})

    def _announce(self, run: SimRun) -> None:
        self._send(
            run,
            {
                "event": "state",
                "id": next(run.sequence),
                "data": {"state": run.state, "t": run.sim.now, "error": run.error},
            },
        )

    @staticmethod
    def _send(run: SimRun, message: dict[str, Any]) -> None:
        for queue in list(run.subscribers):
            if queue.full():  # a slow client loses its oldest frames, not the server its memory
                queue.get_nowait()
            queue.put_nowait(message)
