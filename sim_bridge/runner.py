"""The bridge: simulation runs inside the server, persisted into the robot's LOM as they go.

A run is built from the robot's stored nodes: each node's behaviour is what
its performance-model reference resolves to in the registry.  While it runs,
a driver on the event loop wakes ``sim_persist_hz`` times a wall second.  On
a worker thread it steps the simulation up to where the real-time factor
says it should be.  In one transaction it then writes every changed network
variable into the nodes' control models (so the legs' localisation models,
whose joints read those variables, pose the scene), appends the legs'
angles to the robot's pose log, and appends the frame's events (``pose``,
``nv``, ``bandwidth``) to the event log, from which every process's streams
read.  The model itself never reads the wall clock; only this driver does,
to pace it.

Several processes may serve one database.  Each run is a row every process
reads, and exactly one process leads it: the one holding its lease
(storage.leases).  The leader keeps the simulation in memory, drives it,
and every ``sim_checkpoint_s`` saves its whole state into the row, in the
same transaction as that frame.  A call to a run another process leads is
forwarded to it through the event log (``control/<run>``, answered on
``reply/<key>``).  Every process looks for runs nobody leads every
``sim_claim_s``: when a leader dies its lease frees, another process takes
it, drops the pose samples taken after the last saved state, and goes on
from that state.  A frame's row write names its leader, so a process that
lost its lease unknowingly cannot write over its successor.

A run starts at power-up, standing with its legs centred, whatever its
nodes' variables held; the first frame writes every simulated variable, so
a lesion is set on a run once it exists.  An input written over REST (or
MQTT) reaches the run as an ``nv`` event.  A run's t = 0 falls at
``log_offset_s`` on the robot's pose log, just after whatever the log held
when the run was made, so successive runs never overlap in an animation.
"""

from __future__ import annotations

import asyncio
import contextvars
import logging
import os
import random
import secrets
import socket
import time
from collections.abc import Awaitable, Callable
from typing import Any

import anyio
from anyio import to_thread
from sqlalchemy.exc import IntegrityError, OperationalError, SQLAlchemyError
from sqlalchemy.orm import Session

from lom.errors import Conflict, LomError, NotFound, Unavailable
from lom.sims import SimCreate, SimPublic
from sim_bridge.forwarding import CONTROL, KEYED, OPS, REPLY, RunOp, error_data, rebuilt
from sim_bridge.frames import Batch, FrameCounts, collect, step_and_sample
from sim_bridge.sim import codec
from sim_bridge.sim.fieldbus import Channel
from sim_bridge.sim.run import NodeSpec, RunConfig, Simulation
from sim_bridge.sim_run import SimRun, SimulationError, bandwidth_report
from sim_bridge.specs import robot_specs
from storage import events, live, orm, pose_log, sim_runs
from storage.config import Settings
from storage.db import Database
from storage.events import Entry
from storage.hub import Hub
from storage.leases import Leases
from storage.types import utcnow

log = logging.getLogger(__name__)

CATCH_UP_S = 45.0
"""The most simulated time one frame steps (enough for speed 1000 at 25 Hz): a run that fell
far behind is paced afresh rather than stalling the server."""
STEP_CHUNK_S = 30.0
"""A manual step persists every this many simulated seconds: one transaction each."""
MAX_SPEED_BUDGET = 0.5
"""At speed max, the share of each frame's wall time spent stepping."""
CHUNK_TICKS = 200
"""Ticks stepped under a run's lock at a time: the event loop reads a run between chunks."""
FORWARD_TRIES = 2
"""A forwarded call whose leader did not answer is sent again (same key) this many times in all."""


class Answer:
    """The idempotency key of the call in hand, and whether its reply is written yet."""

    def __init__(self, key: str) -> None:
        self.key = key
        self.stored = False


_ANSWER: contextvars.ContextVar[Answer | None] = contextvars.ContextVar("lom_answer", default=None)


class Runs:
    """This process's part in every run: those it leads, and the way to those it does not."""

    def __init__(self, database: Database, settings: Settings, hub: Hub) -> None:
        self.database = database
        self.settings = settings
        self.hub = hub
        self.leases = Leases(settings.database_url)
        self.identity = f"{socket.gethostname()}:{os.getpid()}:{secrets.token_hex(3)}"
        self.runs: dict[str, SimRun] = {}
        """The runs this process leads, and those that ended here."""
        self._driver: asyncio.Task[None] | None = None
        self._claimer: asyncio.Task[None] | None = None
        self._idle = asyncio.Event()
        self._idle.set()
        self._creating = asyncio.Lock()
        self._taking = asyncio.Lock()
        self._answering: set[asyncio.Task[None]] = set()
        self._calls: dict[str, asyncio.Lock] = {}
        """The keyed calls in hand here, by key."""
        self._held: dict[str, Batch] = {}
        """Each run's frames the database has not taken yet, merged into one batch."""
        self.frame_counts = FrameCounts()
        """This process's frames merged, thinned and lost (GET /health)."""

    def listen(self) -> None:
        """Take calls forwarded here and inputs written anywhere, from the hub."""
        self.hub.listen(self._wants_control, self._on_control)
        self.hub.listen(self._wants_input, self._on_input)
        self.hub.listen(self._wants_deleted, self._on_deleted)

    async def start(self) -> None:
        """Listen, and lead the runs nobody leads, now and from time to time."""
        self.listen()
        await self._claim_once()  # runs left by a process that went while none served
        self._claimer = asyncio.get_running_loop().create_task(self._claim_forever())

    # -- what every process answers --------------------------------------------------------

    async def create(self, request: SimCreate) -> SimPublic:
        """Checked and added in one transaction: two processes cannot both take the last
        place, nor both start a run of one robot."""
        async with self._creating:
            specs, last = await to_thread.run_sync(self._load, request.robot)
            run = await to_thread.run_sync(self._insert, request, specs, last)
        return run.public()

    async def listing(self, sites: tuple[str, ...] | None = None) -> list[SimPublic]:
        """Every run (of ``sites``, for a limited caller), as fresh as its leader's last frame."""
        found = await to_thread.run_sync(self._rows, sites)
        return [self._public_of(row) for row in found]

    async def get(self, run_id: str) -> SimPublic:
        run = self.runs.get(run_id)
        if run is not None and run.state in sim_runs.LIVE:
            return run.public()
        # an ended run's row holds its last state, and says whether it is deleted yet
        return SimPublic.model_validate((await to_thread.run_sync(self._row, run_id)).public)

    async def robot_of(self, run_id: str) -> str | None:
        run = self.runs.get(run_id)
        if run is not None and run.state in sim_runs.LIVE:
            return run.robot
        try:
            return (await to_thread.run_sync(self._row, run_id)).robot
        except NotFound:
            return None

    async def call(
        self, run_id: str, op: RunOp, args: dict[str, Any] | None = None, key: str | None = None
    ) -> Any:
        """Do ``op`` to the run here if this process leads it, else have its leader do it.

        ``key`` (made up if not given) names the call: its answer is stored in the
        event log (``reply/<key>``) in the transaction that saves the op's effect, so
        the same call again, here or at a new leader, gets that answer instead of
        doing it twice.  A leader that does not answer is asked again, same key.
        """
        if op not in OPS:
            raise NotFound(f"no operation {op!r}", loc=("op",))
        op, args = RunOp(op), args or {}
        key = key or secrets.token_hex(12)
        for attempt in range(1, FORWARD_TRIES + 1):
            try:
                return await self._call_once(run_id, op, args, key)
            except _NoAnswer as exc:
                if attempt == FORWARD_TRIES:
                    raise Unavailable(str(exc)) from None
                log.warning("%s; asking again with the same key", exc)
        raise AssertionError("unreachable")

    async def _call_once(self, run_id: str, op: RunOp, args: dict[str, Any], key: str) -> Any:
        run = self.runs.get(run_id)
        if run is not None:
            return await self._do(run, op, args, key)
        row = await to_thread.run_sync(self._row, run_id)
        if row.state in sim_runs.ENDED:  # nobody leads it: the row answers
            if op is RunOp.delete:
                await to_thread.run_sync(self._delete_row, row.n)
                return None
            if op is RunOp.stop:
                return row.public
            if op is not RunOp.bandwidth:
                raise Conflict(f"{run_id} has {row.state}; create a new run", loc=("id",))
        elif (taken := await self._lead_now(row.n)) is not None:
            return await self._do(taken, op, args, key)  # nobody led it: this process does now
        return await self._forward(run_id, op, args, key)

    # -- this process as a run's leader ----------------------------------------------------

    async def _do(
        self,
        run: SimRun,
        op: RunOp,
        args: dict[str, Any],
        key: str | None = None,
        answer: Answer | None = None,
    ) -> Any:
        """``op`` done once per ``key``: a repeat answers as the first did.  ``answer``
        says whether this call wrote the reply (a repeat, or a passing error, did not)."""
        if key is None or op not in KEYED:
            return await self._op(run, op, args)
        # the same call again while the first is still in hand (a caller that gave up
        # waiting) waits for it, then finds its answer stored
        lock = self._calls.setdefault(key, asyncio.Lock())
        try:
            async with lock:
                return await self._do_once(run, op, args, key, answer)
        finally:
            if not lock.locked():
                self._calls.pop(key, None)

    async def _do_once(
        self, run: SimRun, op: RunOp, args: dict[str, Any], key: str, answer: Answer | None
    ) -> Any:
        stored = await to_thread.run_sync(self._stored_reply, key)
        if stored is not None:
            if "error" in stored:
                raise rebuilt(stored["error"])
            return stored.get("ok")
        answer = answer or Answer(key)
        token = _ANSWER.set(answer)
        try:
            result = await self._op(run, op, args)
        except Unavailable:
            raise  # passing (busy, moved): the same call again may well succeed
        except LomError as exc:
            if not answer.stored:
                data = {"error": error_data(exc)}
                await to_thread.run_sync(self._emit, REPLY + key, "reply", data)
                answer.stored = True
            raise
        finally:
            _ANSWER.reset(token)
        if not answer.stored:  # nothing was saved (a start of a run running already)
            await to_thread.run_sync(self._emit, REPLY + key, "reply", {"ok": result})
            answer.stored = True
        return result

    def _stored_reply(self, key: str) -> dict[str, Any] | None:
        with self.database.read() as session:
            return sim_runs.stored_reply(session, REPLY + key)

    async def _op(self, run: SimRun, op: RunOp, args: dict[str, Any]) -> Any:
        await self.hub.sync()  # inputs committed before this call reach the run first
        return await _DOING[op](self, run, args)

    async def _start_op(self, run: SimRun, args: dict[str, Any]) -> Any:
        return (await self.start_run(run, args.get("speed"))).public().model_dump(mode="json")

    async def _pause_op(self, run: SimRun, args: dict[str, Any]) -> Any:
        return (await self.pause(run)).public().model_dump(mode="json")

    async def _stop_op(self, run: SimRun, args: dict[str, Any]) -> Any:
        return (await self.stop(run)).public().model_dump(mode="json")

    async def _step_op(self, run: SimRun, args: dict[str, Any]) -> Any:
        return (await self.step(run, int(args["ticks"]))).public().model_dump(mode="json")

    async def _delete_op(self, run: SimRun, args: dict[str, Any]) -> Any:
        await self.delete(run)
        return None

    async def _bandwidth_op(self, run: SimRun, args: dict[str, Any]) -> Any:
        return await to_thread.run_sync(
            bandwidth_report, run, float(args["window_s"]), float(args["since_s"])
        )

    def live(self, run: SimRun) -> SimRun:
        if run.state in sim_runs.ENDED:
            raise Conflict(f"{run.id} has {run.state}; create a new run", loc=("id",))
        return run

    async def start_run(self, run: SimRun, speed: float | None) -> SimRun:
        self.live(run)
        if run.state != "running" or speed != run.speed:
            run.wall0, run.sim0 = time.monotonic(), run.sim.now  # pace from here
        changed = run.state != "running" or speed != run.speed
        run.speed = speed
        if run.state != "running":
            run.state = "running"
            self._drive_soon()
        if changed:
            await to_thread.run_sync(self._save_state, run, False, True)
        return run

    async def pause(self, run: SimRun) -> SimRun:
        self.live(run)
        if run.state == "running":
            run.state = "paused"
            await self._settled()
            await to_thread.run_sync(self._save_state, run, True, True)
        return run

    async def stop(self, run: SimRun) -> SimRun:
        if run.state not in sim_runs.ENDED:
            run.state = "stopped"
            await self._settled()
            async with run.guard:  # a step in progress ends at its next chunk
                pass
            await to_thread.run_sync(self._save_state, run, False, True)
            await to_thread.run_sync(self.leases.release, run.n)
        return run

    async def delete(self, run: SimRun) -> None:
        await self.stop(run)
        self.runs.pop(run.id, None)
        await to_thread.run_sync(self._delete_row, run.n)

    async def step(self, run: SimRun, ticks: int) -> SimRun:
        """Advance a run that is not running by ``ticks``, persisting as it goes (a
        transaction every ``STEP_CHUNK_S`` simulated seconds, so other writers get a turn)."""
        self.live(run)
        if run.state == "running":
            raise Conflict(f"{run.id} is running; pause it to step it", loc=("id",))
        await self._settled()  # a pause just asked for: its last frame first
        async with run.guard:
            chunk = max(1, round(STEP_CHUNK_S / run.sim.clock.dt))
            left = ticks
            while left > 0 and run.state not in sim_runs.ENDED:
                plan: list[tuple[SimRun, int | None]] = [(run, min(left, chunk))]
                left -= min(left, chunk)
                try:
                    # no checkpoint before the step's end: a successor redoing a step whose
                    # answer was never saved starts from the state before it
                    frames = await to_thread.run_sync(self._frames, plan, 0.0, False)
                except SimulationError as exc:  # the model could not go on: the run fails
                    await self._fail(run, str(exc))
                    raise Conflict(str(exc), loc=("id",)) from exc
                for done, frame in frames:
                    if frame is None:
                        await self._ended(done)
                # a chunk the database did not take is held: the next write carries it
            if run.state == "created":
                run.state = "paused"
            if run.state not in sim_runs.ENDED:
                await to_thread.run_sync(self._save_state, run, True, True)
        return run

    async def aclose(self) -> None:
        if self._claimer is not None:
            self._claimer.cancel()
        for task in list(self._answering):
            task.cancel()
        # a process shutting down hands its runs on: they stay live, the next leader resumes
        for run in self.runs.values():
            if run.state == "running":
                run.state = "paused"  # in memory only: stops the driver after this frame
        await self._settled()
        for run in list(self.runs.values()):
            async with run.guard:
                pass
        await to_thread.run_sync(self._flush_held)
        self.leases.close()

    # -- forwarding ------------------------------------------------------------------------

    async def _forward(self, run_id: str, op: RunOp, args: dict[str, Any], key: str) -> Any:
        subscription = await self.hub.subscribe(frozenset({REPLY + key}))
        try:
            # answered already (a repeat of a call whose answer was lost on its way)?
            stored = await to_thread.run_sync(self._stored_reply, key) if op in KEYED else None
            entry: Entry | None
            if stored is not None:
                entry = Entry(0, REPLY + key, "reply", stored, utcnow())
            else:
                await to_thread.run_sync(
                    self._emit, CONTROL + run_id, op, {"args": args, "reply": key}
                )
                entry = await subscription.get(self.settings.sim_forward_timeout_s)
        except TimeoutError:
            raise _NoAnswer(
                f"no process answered for {run_id} within "
                f"{self.settings.sim_forward_timeout_s:g} s (its leader may be changing); "
                "try again"
            ) from None
        finally:
            self.hub.unsubscribe(subscription)
        if entry is None:
            raise Unavailable("this process is shutting down; try again")
        if "error" in entry.data:
            raise rebuilt(entry.data["error"])
        return entry.data.get("ok")

    def _wants_control(self, entry: Entry) -> bool:
        return entry.topic.startswith(CONTROL) and entry.topic[len(CONTROL) :] in self.runs

    def _on_control(self, entry: Entry) -> None:
        task = asyncio.get_running_loop().create_task(self._answer(entry))
        self._answering.add(task)
        task.add_done_callback(self._answering.discard)

    async def _answer(self, entry: Entry) -> None:
        run = self.runs.get(entry.topic[len(CONTROL) :])
        if run is None or entry.kind not in OPS:
            return
        op = RunOp(entry.kind)
        key = str(entry.data["reply"])
        answer = Answer(key)
        try:
            data: dict[str, Any] = {"ok": await self._do(run, op, entry.data["args"], key, answer)}
        except LomError as exc:
            data = {"error": error_data(exc)}
        if not answer.stored:  # a keyed op's reply was written with its effect
            # a repeat's or a passing error's answer: for the caller, not kept as the reply
            kind = "passing" if op in KEYED else "reply"
            await to_thread.run_sync(self._emit, REPLY + key, kind, data)

    def _emit(self, topic: str, kind: str, data: dict[str, Any]) -> None:
        with self.database.write() as session:
            events.emit(session, topic, kind, data)

    def _wants_deleted(self, entry: Entry) -> bool:
        return entry.kind == "state" and entry.data.get("state") == "deleted"

    def _on_deleted(self, entry: Entry) -> None:
        run_id = entry.topic[len("run/") :]
        self.runs.pop(run_id, None)
        self._held.pop(run_id, None)  # a deleted run's frames are wanted by nobody

    # -- inputs from outside ---------------------------------------------------------------

    def _wants_input(self, entry: Entry) -> bool:
        return entry.kind == "nv" and entry.data.get("source") != "sim" and bool(self.runs)

    def _on_input(self, entry: Entry) -> None:
        for node, values in entry.data.get("values", {}).items():
            for run in self.runs.values():
                if run.state in sim_runs.ENDED:
                    continue
                bus = run.sim.bus
                for name, value in values.items():
                    try:
                        index = bus.index(node, name)
                    except NotFound:
                        continue
                    found = bus.variables[index]
                    if found.simulated and found.direction == "in":
                        run.inbox.append((node, name, value))

    # -- leadership ------------------------------------------------------------------------

    async def _claim_forever(self) -> None:
        while True:
            await anyio.sleep(self.settings.sim_claim_s)
            try:
                await self._claim_once()
            except (OperationalError, OSError, Unavailable) as exc:
                log.warning("runs could not be claimed: %s", exc)

    async def _claim_once(self) -> None:
        healthy = await to_thread.run_sync(self.leases.healthy)
        held = self.leases.held()
        for run in list(self.runs.values()):
            if run.state in sim_runs.LIVE and (not healthy or run.n not in held):
                self._abandon(run, "its lease was lost")
        for n in await to_thread.run_sync(self._unled):
            await self._lead_now(n)

    async def _lead_now(self, n: int) -> SimRun | None:
        """Take run ``n`` if no process holds its lease (its leader just died, say), rather
        than forward a call to nobody; the run, or None if another process leads it."""
        async with self._taking:  # one take-over at a time: a run is never made twice
            if (held := self.runs.get(f"sim-{n}")) is not None:
                return held
            if not await to_thread.run_sync(self.leases.acquire, n):
                return None
            taken = await to_thread.run_sync(self._take_over, n)
            if taken is None:
                await to_thread.run_sync(self.leases.release, n)
                return None
            self.runs[taken.id] = taken
        log.info("%s now leads %s, from t=%.2f s", self.identity, taken.id, taken.sim.now)
        if taken.state == "running":
            taken.wall0, taken.sim0 = time.monotonic(), taken.sim.now
            self._drive_soon()
        return taken

    def _abandon(self, run: SimRun, why: str) -> None:
        """Stop driving a run another process may lead now; write nothing more of it."""
        log.warning("%s no longer leads %s: %s", self.identity, run.id, why)
        self.runs.pop(run.id, None)
        self._lose(run)

    def _unled(self) -> list[int]:
        with self.database.read() as session:
            return [n for n in sim_runs.live_numbers(session) if f"sim-{n}" not in self.runs]

    def _take_over(self, n: int) -> SimRun | None:
        """Lead run ``n`` from its last saved state: the samples after it are dropped, and
        the inputs written since reach the model before its first step."""
        with self.database.write() as session:
            row = sim_runs.claim(session, n)
            if row is None or row.state not in sim_runs.LIVE:  # (claim's rows are live)
                return None
            try:
                if row.checkpoint is None:  # never stepped: as it was made
                    specs = robot_specs(session, row.robot)
                    request = SimCreate.model_validate(row.request)
                    run = self._new_run(request, specs, row.log_offset_s)
                    run.id, run.n, run.created_at = row.id, n, row.created_at
                    run.state = row.state  # it may have started, never stepped
                    run.speed = row.speed
                else:
                    run = SimRun.restored(row)
            except LomError as exc:  # its robot is gone, say: the run ends, the claims go on
                log.warning("%s cannot be led again: %s", row.id, exc)
                sim_runs.fail(session, row, f"cannot be resumed: {exc}")
                return None
            pose_log.drop_after(session, row.robot, run.sampled_to)
            bus = run.sim.bus
            wanted = [v for v in bus.variables if v.simulated and v.direction == "in"]
            for i, value in live.stored_values(session, [(v.node, v.name) for v in wanted]):
                v = wanted[i]
                if codec.to_scalar(v.type, value) != bus.values[v.index]:
                    run.inbox.append((v.node, v.name, value))
            row.leader = self.identity
            run.saved_at = time.monotonic()
            events.emit(
                session,
                events.run_topic(row.id),
                "state",
                {"state": run.state, "t": run.sim.now, "error": None, "resumed": True},
            )
            return run

    # -- creating --------------------------------------------------------------------------

    def _load(self, robot: str) -> tuple[list[NodeSpec], float | None]:
        with self.database.read() as session:
            return robot_specs(session, robot), pose_log.last_t(session, robot)

    def _new_run(self, request: SimCreate, specs: list[NodeSpec], log_offset_s: float) -> SimRun:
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
            id="",
            n=0,
            robot=request.robot,
            request=request,
            sim=sim,
            log_offset_s=log_offset_s,
            created_at=utcnow(),
        )
        run.persisted = [None] * len(sim.bus.variables)  # the first frame writes them all
        return run

    def _insert(self, request: SimCreate, specs: list[NodeSpec], last: float | None) -> SimRun:
        run = self._new_run(request, specs, 0.0 if last is None else float(last) + 1.0)
        try:
            with self.database.write() as session:
                row = sim_runs.add(
                    session,
                    request,
                    speed=run.speed,
                    log_offset_s=run.log_offset_s,
                    leader=self.identity,
                    created_at=run.created_at,
                    max_runs=self.settings.sim_max_runs,
                )
                run.id, run.n = row.id, row.n
                if not self.leases.acquire(run.n):  # cannot be: the row is not committed yet
                    raise Unavailable("the new run's lease is taken; try again")
                row.public = run.public_under_lock().model_dump(mode="json")
                events.emit(
                    session,
                    events.run_topic(run.id),
                    "state",
                    {"state": "created", "t": 0.0, "error": None},
                )
        except IntegrityError:  # another process made a run of this robot meanwhile
            self.leases.release(run.n)
            raise Conflict(
                f"robot {request.robot!r} has a run already; stop it first", loc=("robot",)
            ) from None
        except BaseException:
            if run.n:
                self.leases.release(run.n)
            raise
        self.runs[run.id] = run
        return run

    # -- rows ------------------------------------------------------------------------------

    def _row(self, run_id: str) -> orm.SimRunRow:
        with self.database.read() as session:
            return sim_runs.get(session, run_id)

    def _rows(self, sites: tuple[str, ...] | None) -> list[orm.SimRunRow]:
        with self.database.read() as session:
            return sim_runs.listing(session, sites)

    def _public_of(self, row: orm.SimRunRow) -> SimPublic:
        run = self.runs.get(row.id)
        if run is not None and run.state in sim_runs.LIVE:
            return run.public()
        return SimPublic.model_validate(row.public)

    def _delete_row(self, n: int) -> None:
        with self.database.write() as session:
            sim_runs.remove(session, n)

    def _save_state(self, run: SimRun, checkpoint: bool = False, answers: bool = False) -> None:
        """Write the run's state (and with ``checkpoint``, its whole model) and say so; with
        ``answers``, the reply to the call in hand too (its effect and its answer commit
        together)."""
        answer = _ANSWER.get() if answers else None
        with run.lock:
            public = run.public_under_lock().model_dump(mode="json")
            saved = run.checkpoint() if checkpoint and run.state in sim_runs.LIVE else None
        values: dict[str, Any] = {
            "state": run.state,
            "speed": run.speed,
            "error": run.error,
            "public": public,
            "updated_at": utcnow(),
        }
        if saved is not None:
            values["checkpoint"] = saved
        elif run.state in sim_runs.ENDED:
            values["checkpoint"] = None  # never resumed: no need to keep it
        held = self._held.pop(run.id, None)
        written = False
        try:
            with self.database.write() as session:
                if held is not None:  # the frames not written yet go first, in this transaction
                    written = self._write_held(session, held)
                sim_runs.fenced_update(session, run.n, self.identity, values)
                events.emit(
                    session,
                    events.run_topic(run.id),
                    "state",
                    {"state": run.state, "t": run.sim.now, "error": run.error},
                )
                if answer is not None:
                    events.emit(session, REPLY + answer.key, "reply", {"ok": public})
        except sim_runs.Fenced:
            if held is not None:
                self._held[run.id] = held  # counted lost with the run
            self._abandon(run, "another process leads it")
            raise Unavailable(f"{run.id} has moved to another process; try again") from None
        except BaseException:
            if held is not None:  # still to be written, by the next frame or save
                self._held.setdefault(run.id, held)
            raise
        if held is not None and written:
            held.done()
        if answer is not None:
            answer.stored = True
        if saved is not None:
            run.saved_at = time.monotonic()

    def _write_held(self, session: Session, held: Batch) -> bool:
        """Write ``held`` in a savepoint of ``session``; whether it could be (if not, because
        a node went under the run, its frames are counted lost)."""
        try:
            with session.begin_nested():
                held.write(session, self.identity)
        except LomError as exc:
            log.warning("simulation %s lost %d frames: %s", held.run.id, held.frames, exc.message)
            self.frame_counts.add(lost=held.frames)
            return False
        return True

    def _hold(self, batch: Batch) -> None:
        """Keep a batch the database did not take, for the run's next frame to carry."""
        self._held[batch.run.id] = batch
        self.frame_counts.add(merged=1)

    def _lose(self, run: SimRun) -> None:
        held = self._held.pop(run.id, None)
        if held is not None:
            log.warning("simulation %s lost %d frames not yet written", run.id, held.frames)
            self.frame_counts.add(lost=held.frames)

    def _flush_held(self) -> None:
        """At shutdown: write what is held, or count it lost."""
        for run_id, held in list(self._held.items()):
            try:
                with self.database.write() as session:
                    held.write(session, self.identity)
            except (LomError, SQLAlchemyError, sim_runs.Fenced) as exc:
                log.warning(
                    "simulation %s lost %d frames at shutdown: %s", run_id, held.frames, exc
                )
                self.frame_counts.add(lost=held.frames)
            else:
                held.done()
            self._held.pop(run_id, None)

    async def _fail(self, run: SimRun, error: str) -> None:
        run.state, run.error = "failed", error
        await self._ended(run)

    async def _ended(self, run: SimRun) -> None:
        try:
            await to_thread.run_sync(self._save_state, run)
        except (Unavailable, OperationalError) as exc:
            log.warning("simulation %s ended but could not say so: %s", run.id, exc)
        await to_thread.run_sync(self.leases.release, run.n)

    # -- the driver ------------------------------------------------------------------------

    def _drive_soon(self) -> None:
        if self._driver is None or self._driver.done():
            self._driver = asyncio.get_running_loop().create_task(self._drive())
            self._driver.add_done_callback(self._driver_ended)

    def _driver_ended(self, task: asyncio.Task[None]) -> None:
        """A driver that died of an unforeseen error fails its runs, visibly, rather than
        leaving them 'running' with nothing driving them."""
        if task.cancelled() or task.exception() is None:
            return
        error = task.exception()
        log.error("the simulation driver stopped: %r", error)
        for run in self.runs.values():
            if run.state == "running":
                asyncio.get_running_loop().create_task(
                    self._fail(run, f"the driver stopped: {error!r}")
                )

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
                await self._fail(exc.run, str(exc))
                continue
            finally:
                self._idle.set()
            for run, frame in frames:
                if frame is None:
                    await self._ended(run)
            next_at += period
            delay = next_at - time.monotonic()
            if delay < -1.0:  # far behind (a slow disk, a busy machine): pace afresh
                next_at = time.monotonic()
                for run in running:
                    run.wall0, run.sim0 = next_at, run.sim.now
                delay = 0.0
            await anyio.sleep(max(0.0, delay))

    def _frames(
        self, plan: list[tuple[SimRun, int | None]], budget_s: float, checkpoints: bool = True
    ) -> list[tuple[SimRun, dict[str, Any] | None]]:
        """Step each run (``None``: as far as its share of ``budget_s`` allows), then persist
        them all in one transaction; each run's frame (None: the run failed or moved)."""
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
        pending = [(run, self._collect(run, checkpoints)) for run, _ in plan]
        try:
            with self.database.write() as session:
                for _, batch in pending:
                    batch.write(session, self.identity)
        except OperationalError as exc:
            # the database is busy or gone for now: the next frame carries these
            log.warning("simulations could not persist (held for the next frame): %s", exc)
            for _, batch in pending:
                self._hold(batch)
            return [(run, batch.frame) for run, batch in pending]
        except (LomError, SQLAlchemyError, sim_runs.Fenced):
            return self._frames_apart(pending)
        for _, batch in pending:
            batch.done()
        return [(run, batch.frame) for run, batch in pending]

    def _frames_apart(
        self, pending: list[tuple[SimRun, Batch]]
    ) -> list[tuple[SimRun, dict[str, Any] | None]]:
        """A write failed for some run (a node deleted or rewired under it, a run another
        process took): persist each on its own, and give up only the runs that cannot be."""
        out: list[tuple[SimRun, dict[str, Any] | None]] = []
        for run, batch in pending:
            try:
                with self.database.write() as session:
                    batch.write(session, self.identity)
            except OperationalError as exc:  # busy after all: the next frame carries it
                log.warning("simulation %s could not persist (held): %s", run.id, exc)
                self._hold(batch)
                out.append((run, batch.frame))
                continue
            except sim_runs.Fenced:
                self._held[run.id] = batch  # counted lost with the run
                self._abandon(run, "another process leads it")
                out.append((run, batch.frame))
                continue
            except (LomError, SQLAlchemyError) as exc:
                message = exc.message if isinstance(exc, LomError) else str(exc)
                self.frame_counts.add(lost=batch.frames)
                run.state, run.error = "failed", message
                log.warning("simulation %s failed: %s", run.id, message)
                out.append((run, None))  # said on the loop, by whoever awaited the frame
                continue
            batch.done()
            out.append((run, batch.frame))
        return out

    def _step_and_sample(self, run: SimRun, ticks: int) -> int:
        every = max(1, round(1.0 / (self.settings.sim_persist_hz * run.sim.clock.dt)))
        return step_and_sample(run, ticks, every)

    def _collect(self, run: SimRun, checkpoints: bool = True) -> Batch:
        """What a frame writes for ``run`` (:func:`sim_bridge.frames.collect`), carrying what
        the database did not take of its last frames."""
        batch = collect(run, self.settings, checkpoints=checkpoints)
        held = self._held.pop(run.id, None)
        if held is None:
            return batch
        merged, thinned = held.merged_into(batch, self.settings.sim_samples_held)
        if thinned:
            self.frame_counts.add(thinned=thinned)
        return merged


_DOING: dict[RunOp, Callable[[Runs, SimRun, dict[str, Any]], Awaitable[Any]]] = {
    RunOp.start: Runs._start_op,
    RunOp.pause: Runs._pause_op,
    RunOp.stop: Runs._stop_op,
    RunOp.step: Runs._step_op,
    RunOp.delete: Runs._delete_op,
    RunOp.bandwidth: Runs._bandwidth_op,
}
"""What each op does to a run this process leads."""


class _NoAnswer(Exception):
    """No process answered a forwarded call in time."""
