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
import bisect
import itertools
import logging
import random
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

import anyio
from anyio import to_thread
from sqlalchemy.exc import OperationalError, SQLAlchemyError
from sqlalchemy.orm import Session

from lom.errors import Conflict, LomError, NotFound, TooMany, Unavailable
from lom.sims import BandwidthPublic, LegPublic, RunState, SimCreate, SimPublic
from sim_bridge.sim import bandwidth, codec
from sim_bridge.sim.codec import Scalar
from sim_bridge.sim.fieldbus import Channel
from sim_bridge.sim.run import NodeSpec, RunConfig, Simulation
from sim_bridge.specs import robot_specs
from storage import live, pose_log
from storage.config import Settings
from storage.db import Database
from storage.types import utcnow

log = logging.getLogger(__name__)

CATCH_UP_S = 45.0
"""The most simulated time one frame steps (enough for speed 1000 at 25 Hz): a run that fell
far behind is paced afresh rather than stalling the server."""
STEP_CHUNK_S = 30.0
"""A manual step persists every this many simulated seconds: one transaction each."""
MAX_SAMPLES_HELD = 50_000
"""Pose samples kept for a database that will not take them; beyond, the oldest are dropped."""
MAX_SPEED_BUDGET = 0.5
"""At speed max, the share of each frame's wall time spent stepping."""
QUEUE_FRAMES = 256
"""Frames a stream subscriber may lag before its oldest are dropped."""
PRUNE_EVERY_S = 60.0
RECENT_S = 10.0
"""The window of a run's state's bandwidth figures."""
CHUNK_TICKS = 200
"""Ticks stepped under a run's lock at a time: the event loop reads a run between chunks."""
PACKET_WINDOW_S = 600.0
"""Simulated seconds of packets a run in the server keeps for its bandwidth reports."""
SWITCH_INTERVAL_S = 0.001


@dataclass(slots=True)
class SimRun:
    id: str
    robot: str
    request: SimCreate
    sim: Simulation
    log_offset_s: float
    created_at: datetime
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
    wall0: float = 0.0
    sim0: float = 0.0
    sequence: itertools.count[int] = field(default_factory=itertools.count)
    guard: asyncio.Lock = field(default_factory=asyncio.Lock)
    """Held by a step in progress, so stopping waits for it."""

    def public(self) -> SimPublic:
        with self.lock:
            return self._public()

    def _public(self) -> SimPublic:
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
            legs=self._legs(),
            bandwidth=BandwidthPublic(
                window_s=RECENT_S,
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
        self._driver: asyncio.Task[None] | None = None
        self._idle = asyncio.Event()
        self._idle.set()
        self._ids = itertools.count(1)
        self._creating = asyncio.Lock()

    # -- life cycle ------------------------------------------------------------------------

    async def create(self, request: SimCreate) -> SimRun:
        """Checked and added under one lock: two requests cannot both take the last place."""
        async with self._creating:
            self._check_room(request)
            specs, last = await to_thread.run_sync(self._load, request.robot)
            self._check_room(request)  # runs may have ended meanwhile, never begun
            return self._add(request, specs, last)

    def _load(self, robot: str) -> tuple[list[NodeSpec], float | None]:
        with self.database.read() as session:
            return robot_specs(session, robot), pose_log.last_t(session, robot)

    def _check_room(self, request: SimCreate) -> None:
        live_runs = [r for r in self.runs.values() if r.state not in ("stopped", "failed")]
        if len(live_runs) >= self.settings.sim_max_runs:
            raise TooMany(
                f"{len(live_runs)} runs exist already, the most this server keeps "
                f"(LOM_SIM_MAX_RUNS); stop or delete one first"
            )
        taken = next((r for r in live_runs if r.robot == request.robot), None)
        if taken is not None:
            # two runs would write the same nodes' variables and pose log over each other
            raise Conflict(
                f"robot {request.robot!r} has a run already ({taken.id}, {taken.state}); "
                "stop it first",
                loc=("robot",),
            )

    def _add(self, request: SimCreate, specs: list[NodeSpec], last: float | None) -> SimRun:
        config = RunConfig(
            controller=request.controller,
            gait=request.gait,
            profile=request.profile,
            seed=request.seed,
            tick_s=request.tick_s,
            channel=Channel(packet_bits=request.packet_bits, ack_bits=request.packet_bits),
        )
        config.check()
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
        run = self.live(run_id)
        if run.state != "running" or speed != run.speed:
            run.wall0, run.sim0 = time.monotonic(), run.sim.now  # pace from here
        run.speed = speed
        if run.state != "running":
            run.state = "running"
            # the frames run on a worker thread, holding the GIL in turns with the event
            # loop: in 1 ms turns (not 5) a request waits less behind a frame
            sys.setswitchinterval(SWITCH_INTERVAL_S)
            if self._driver is None or self._driver.done():
                self._driver = asyncio.get_running_loop().create_task(self._drive())
                self._driver.add_done_callback(self._driver_ended)
            self._announce(run)
        return run

    async def pause(self, run_id: str) -> SimRun:
        run = self.live(run_id)
        if run.state == "running":
            run.state = "paused"
            await self._settled()
            self._announce(run)
        return run

    async def stop(self, run_id: str) -> SimRun:
        run = self.get(run_id)
        if run.state not in ("stopped", "failed"):
            run.state = "stopped"
            await self._settled()
            async with run.guard:  # a step in progress ends at its next chunk
                pass
            self._announce(run)
        return run

    async def delete(self, run_id: str) -> None:
        await self.stop(run_id)
        self.runs.pop(run_id, None)

    async def step(self, run_id: str, ticks: int) -> SimRun:
        """Advance a run that is not running by ``ticks``, persisting as it goes (a
        transaction every ``STEP_CHUNK_S`` simulated seconds, so other writers get a turn)."""
        run = self.live(run_id)
        if run.state == "running":
            raise Conflict(f"{run_id} is running; pause it to step it", loc=("id",))
        await self._settled()  # a pause just asked for: its last frame first
        async with run.guard:
            chunk = max(1, round(STEP_CHUNK_S / run.sim.clock.dt))
            left = ticks
            while left > 0 and run.state not in ("stopped", "failed"):
                plan: list[tuple[SimRun, int | None]] = [(run, min(left, chunk))]
                left -= min(left, chunk)
                try:
                    frames = await to_thread.run_sync(self._frames, plan, 0.0)
                except SimulationError as exc:  # the model could not go on: the run fails
                    run.state, run.error = "failed", str(exc)
                    self._announce(run)
                    raise Conflict(str(exc), loc=("id",)) from exc
                for done, frame in frames:
                    self._publish(done, frame)
                if run.samples:  # put back: the database was busy
                    raise Unavailable("the database is busy; the step was not all saved")
        if run.state == "created":
            run.state = "paused"
        return run

    async def aclose(self) -> None:
        for run in self.runs.values():
            if run.state not in ("stopped", "failed"):
                run.state = "stopped"
        await self._settled()
        for run in list(self.runs.values()):
            async with run.guard:
                pass

    def write_input(self, node_id: str, name: str, value: Any) -> None:
        """An input written over REST reaches every run whose robot the node belongs to."""
        for run in list(self.runs.values()):  # a worker thread's view: runs come and go
            if run.state in ("stopped", "failed"):
                continue
            bus = run.sim.bus
            try:
                index = bus.index(node_id, name)
            except NotFound:
                continue
            if not bus.variables[index].simulated:
                continue  # a type the simulation does not carry (a node object's request)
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

    def live(self, run_id: str) -> SimRun:
        """A run that may still change: not stopped or failed (else 409)."""
        run = self.get(run_id)
        if run.state in ("stopped", "failed"):
            raise Conflict(f"{run_id} has {run.state}; create a new run", loc=("id",))
        return run

    def _driver_ended(self, task: asyncio.Task[None]) -> None:
        """A driver that died of an unforeseen error fails its runs, visibly, rather than
        leaving them 'running' with nothing driving them."""
        if task.cancelled() or task.exception() is None:
            return
        error = task.exception()
        log.error("the simulation driver stopped: %r", error)
        for run in self.runs.values():
            if run.state == "running":
                run.state, run.error = "failed", f"the driver stopped: {error!r}"
                self._announce(run)

    async def _settled(self) -> None:
        """Wait for the frame in progress: after it, the driver leaves runs not running alone."""
        if self._driver is not None and not self._driver.done():
            await self._idle.wait()

    async def _drive(self) -> None:
        """One driver for every running run: each frame steps them all on one worker thread
        and persists them in one transaction, so twenty robots cost one commit, not twenty."""
        period = 1.0 / self.settings.sim_persist_hz
        next_at = time.monotonic()
        while True:
            running = [r for r in self.runs.values() if r.state == "running"]
            if not running:
                return
            plan: list[tuple[SimRun, int | None]] = []
            now = time.monotonic()
            for run in running:
                if run.speed is None:
                    plan.append((run, None))
                    continue
                target = run.sim0 + (now - run.wall0) * run.speed
                ticks = round((target - run.sim.now) / run.sim.clock.dt)
                plan.append((run, max(0, min(ticks, round(CATCH_UP_S / run.sim.clock.dt)))))
            self._idle.clear()
            try:
                frames = await to_thread.run_sync(self._frames, plan, period * MAX_SPEED_BUDGET)
            except SimulationError as exc:  # a model could not go on: its run fails, not all
                exc.run.state, exc.run.error = "failed", str(exc)
                self._announce(exc.run)
                continue
            finally:
                self._idle.set()
            for run, frame in frames:
                self._publish(run, frame)
            next_at += period
            delay = next_at - time.monotonic()
            if delay < -1.0:  # far behind (a slow disk, a busy machine): pace afresh
                next_at = time.monotonic()
                for run in running:
                    run.wall0, run.sim0 = next_at, run.sim.now
                delay = 0.0
            await anyio.sleep(max(0.0, delay))

    def _frames(
        self, plan: list[tuple[SimRun, int | None]], budget_s: float
    ) -> list[tuple[SimRun, dict[str, Any] | None]]:
        """Step each run (``None``: as far as its share of ``budget_s`` allows), then persist
        them all in one transaction; each run's frame for its stream."""
        fastest = [run for run, ticks in plan if ticks is None]
        share = budget_s / len(fastest) if fastest else 0.0
        for run, ticks in plan:
            if ticks is None:
                deadline = time.perf_counter() + share
                while time.perf_counter() < deadline:
                    self._step_and_sample(run, 200)
            else:
                done = 0
                while done < ticks:
                    done += self._step_and_sample(run, min(ticks - done, CHUNK_TICKS))
        pending = [(run, self._collect(run)) for run, _ in plan]
        try:
            with self.database.write() as session:
                for run, batch in pending:
                    batch.write(session, run.robot)
        except OperationalError as exc:
            # the database is busy or gone for now: keep the values for the next frame
            log.warning("simulations could not persist: %s", exc)
            for _, batch in pending:
                batch.restore()
            return [(run, batch.frame) for run, batch in pending]
        except (LomError, SQLAlchemyError):
            return self._frames_apart(pending)
        for _, batch in pending:
            batch.done()
        return [(run, batch.frame) for run, batch in pending]

    def _frames_apart(
        self, pending: list[tuple[SimRun, _Batch]]
    ) -> list[tuple[SimRun, dict[str, Any] | None]]:
        """A write failed for some run (a node deleted or rewired under it): persist each on
        its own, and fail only the runs that cannot be."""
        out: list[tuple[SimRun, dict[str, Any] | None]] = []
        for run, batch in pending:
            try:
                with self.database.write() as session:
                    batch.write(session, run.robot)
            except OperationalError as exc:  # busy after all: this run tries again next frame
                log.warning("simulation %s could not persist: %s", run.id, exc)
                batch.restore()
                out.append((run, batch.frame))
                continue
            except (LomError, SQLAlchemyError) as exc:
                message = exc.message if isinstance(exc, LomError) else str(exc)
                run.state, run.error = "failed", message
                log.warning("simulation %s failed: %s", run.id, message)
                out.append((run, None))  # announced on the loop, by whoever awaited the frame
                continue
            batch.done()
            out.append((run, batch.frame))
        return out

    def _step_and_sample(self, run: SimRun, ticks: int) -> int:
        """Step up to ``ticks``, stopping at each pose-sample time to take the legs' angles."""
        sim = run.sim
        every = max(1, round(1.0 / (self.settings.sim_persist_hz * sim.clock.dt)))
        with run.lock, _failing(run):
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

    def _collect(self, run: SimRun) -> _Batch:
        """What a frame writes for ``run``: its changed variables, pose samples, pruning."""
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
                # the packet log too: a run may go on for days; its bandwidth is of the window
                keep = round(PACKET_WINDOW_S / sim.clock.dt)
                run.log_seen = max(0, run.log_seen - bus.forget_before(sim.clock.tick - keep))
            return _Batch(run, changed, marks, samples, prune_before, self._frame(run, changed))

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
        windows = []
        ticks = sim.bus.log_ticks
        while sim.clock.tick - run.window_start >= window:  # every window a frame completed
            end = run.window_start + window  # window k holds ticks (k * w, (k + 1) * w]
            seen = bisect.bisect_right(ticks, end, lo=min(run.log_seen, len(ticks)))
            packets = seen - run.log_seen
            bits = packets * sim.bus.channel.packet_bits
            windows.append(
                {
                    "t": end * sim.clock.dt,
                    "window_s": 1.0,
                    "packets": packets,
                    "utilisation_pct": 100.0 * bits / sim.bus.channel.bit_rate,
                }
            )
            run.window_start, run.log_seen = end, seen
        if windows:
            frame["bandwidth"] = windows
        return frame

    def _publish(self, run: SimRun, frame: dict[str, Any] | None) -> None:
        if frame is None:  # the run failed making it: say so (on the loop, never a worker)
            self._announce(run)
            return
        for kind in ("pose", "nv"):
            if kind in frame:
                self._send(run, {"event": kind, "id": next(run.sequence), "data": frame[kind]})
        for window in frame.get("bandwidth", ()):
            self._send(run, {"event": "bandwidth", "id": next(run.sequence), "data": window})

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


@dataclass(slots=True)
class _Batch:
    """One run's share of a frame's transaction."""

    run: SimRun
    changed: dict[str, dict[str, Any]]
    marks: list[tuple[int, Scalar]]
    samples: list[tuple[float, str, dict[str, float]]]
    prune_before: float | None
    frame: dict[str, Any]

    def write(self, session: Session, robot: str) -> None:
        live.write_values(session, self.changed, utcnow())
        pose_log.append(session, robot, self.samples)
        if self.prune_before is not None:
            pose_log.prune(session, robot, self.prune_before)

    def done(self) -> None:
        for i, value in self.marks:
            self.run.persisted[i] = value

    def restore(self) -> None:
        run = self.run
        with run.lock:
            run.samples[:0] = self.samples
            del run.samples[:-MAX_SAMPLES_HELD]


class SimulationError(Exception):
    """A run's model raised while stepping; carries the run, so only it fails."""

    def __init__(self, run: SimRun, cause: Exception) -> None:
        super().__init__(f"the simulation stopped at t={run.sim.now:.2f} s: {cause!r}")
        self.run = run


@contextmanager
def _failing(run: SimRun) -> Iterator[None]:
    """A domain or arithmetic error inside a model becomes that run's SimulationError."""
    try:
        yield
    except (LomError, ArithmeticError, ValueError, IndexError, KeyError) as exc:
        raise SimulationError(run, exc) from exc
