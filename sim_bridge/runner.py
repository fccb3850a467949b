"""The bridge: simulation runs inside the server, persisted into the robot's LOM as they go.

A run is built from the robot's stored nodes: each node's behaviour is what
its performance-model reference resolves to in the registry.  While it
runs, :mod:`sim_bridge.pacing` steps it against the wall clock and writes,
in one transaction a frame, every changed network variable into the nodes'
control models (so the legs' localisation models, whose joints read those
variables, pose the scene), the legs' angles into the robot's pose log, and
the frame's events (``pose``, ``nv``, ``bandwidth``) into the event log,
from which every process's streams read.

Several processes may serve one database.  Each run is a row every process
reads, and exactly one process leads it (:mod:`sim_bridge.leadership`).
:class:`Runs` is what the API calls: it does an op to a run this process
leads, and forwards it through the event log (:mod:`sim_bridge.forwarding`)
to the leader of any other.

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
import secrets
from collections.abc import Awaitable, Callable
from typing import Any

from anyio import to_thread

from lom.errors import Conflict, LomError, NotFound, Unavailable
from lom.sims import SimCreate, SimPublic
from sim_bridge.forwarding import CONTROL, KEYED, OPS, REPLY, Answer, RunOp, error_data, rebuilt
from sim_bridge.leadership import Leadership
from sim_bridge.pacing import Driver, Plan
from sim_bridge.sim.run import NodeSpec
from sim_bridge.sim_run import SimRun, SimulationError, bandwidth_report
from sim_bridge.specs import robot_specs
from storage import events, orm, pose_log, sim_runs
from storage.config import Settings
from storage.db import Database
from storage.events import Entry
from storage.runtime.hub import Hub, Subscription
from storage.types import utcnow

log = logging.getLogger(__name__)

STEP_CHUNK_S = 30.0
"""A manual step persists every this many simulated seconds: one transaction each."""
ANSWER_GRACE_S = 10.0
"""How long a process closing waits for the forwarded calls it is answering."""
FORWARD_TRIES = 2
"""A forwarded call whose leader did not answer is sent again (same key) this many times in all."""
LEADER_CHECK_S = 1.0
"""How often a forwarded call not yet answered looks whether its run changed hands."""

_ANSWER: contextvars.ContextVar[Answer | None] = contextvars.ContextVar("lom_answer", default=None)
"""The keyed call in hand: the op's state save writes its reply in the same transaction."""


class Runs:
    """This process's part in every run: those it leads, and the way to those it does not."""

    def __init__(self, database: Database, settings: Settings, hub: Hub) -> None:
        self.database = database
        self.settings = settings
        self.hub = hub
        self.leadership = Leadership(
            database,
            settings,
            resumed=lambda run: self.driver.resume(run),
            dropped=lambda run: self.driver.lose(run),
        )
        self.driver = Driver(database, settings, self.leadership)
        self._creating = asyncio.Lock()
        self._answering: set[asyncio.Task[None]] = set()
        self._calls: dict[str, asyncio.Lock] = {}
        """The keyed calls in hand here, by key."""

    def listen(self) -> None:
        """Take calls forwarded here and inputs written anywhere, from the hub."""
        for wants, listener in self._listeners():
            self.hub.listen(wants, listener)

    def _listeners(self) -> list[tuple[Callable[[Entry], bool], Callable[[Entry], None]]]:
        return [
            (self._wants_control, self._on_control),
            (self._wants_input, self._on_input),
            (self._wants_deleted, self._on_deleted),
        ]

    async def start(self) -> None:
        """Listen, and lead the runs nobody leads, now and from time to time."""
        self.listen()
        await self.leadership.start()

    async def aclose(self) -> None:
        for wants, listener in self._listeners():  # a process going answers nothing more
            self.hub.unlisten(wants, listener)
        await self.leadership.stop_claiming()
        # the calls in hand are answered (their writes hold connections of the database's,
        # which its owner disposes of next); one that takes too long is given up
        if self._answering:
            await asyncio.wait(set(self._answering), timeout=ANSWER_GRACE_S)
        for task in list(self._answering):
            task.cancel()
        # a process shutting down hands its runs on: they stay live, the next leader resumes
        led = self.leadership.led
        for run in led.values():
            if run.state == "running":
                run.state = "paused"  # in memory only: stops the driver after this frame
        await self.driver.settled()
        for run in list(led.values()):
            async with run.guard:
                pass
        await to_thread.run_sync(self.driver.flush_held)
        self.leadership.close()

    # -- what every process answers --------------------------------------------------------

    async def create(self, request: SimCreate) -> SimPublic:
        """Checked and added in one transaction: two processes cannot both take the last
        place, nor both start a run of one robot."""
        async with self._creating:
            specs, last = await to_thread.run_sync(self._load, request.robot)
            run = await to_thread.run_sync(self.leadership.lead_new, request, specs, last)
        return run.public()

    async def listing(self, sites: tuple[str, ...] | None = None) -> list[SimPublic]:
        """Every run (of ``sites``, for a limited caller), as fresh as its leader's last frame."""
        found = await to_thread.run_sync(self._rows, sites)
        return [self._public_of(row) for row in found]

    async def get(self, run_id: str) -> SimPublic:
        run = self.leadership.led.get(run_id)
        if run is not None and run.state in sim_runs.LIVE:
            return run.public()
        # an ended run's row holds its last state, and says whether it is deleted yet
        return SimPublic.model_validate((await to_thread.run_sync(self._row, run_id)).public)

    async def robot_of(self, run_id: str) -> str | None:
        run = self.leadership.led.get(run_id)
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
        run = self.leadership.led.get(run_id)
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
        elif (taken := await self.leadership.lead_now(row.n)) is not None:
            return await self._do(taken, op, args, key)  # nobody led it: this process does now
        return await self._forward(run_id, op, args, key, row.leader)

    # -- the ops, done to a run this process leads -----------------------------------------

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
            run.state, run.speed = "running", speed
            self.driver.resume(run)  # paced from here
            await self._save(run)
        return run

    async def pause(self, run: SimRun) -> SimRun:
        self.live(run)
        if run.state == "running":
            run.state = "paused"
            await self.driver.settled()
            await self._save(run, checkpoint=True)
        return run

    async def stop(self, run: SimRun) -> SimRun:
        if run.state not in sim_runs.ENDED:
            run.state = "stopped"
            await self.driver.settled()
            async with run.guard:  # a step in progress ends at its next chunk
                pass
            await self._save(run)
            await to_thread.run_sync(self.leadership.release, run)
        return run

    async def delete(self, run: SimRun) -> None:
        await self.stop(run)
        self.leadership.forget(run.id)
        await to_thread.run_sync(self._delete_row, run.n)

    async def step(self, run: SimRun, ticks: int) -> SimRun:
        """Advance a run that is not running by ``ticks``, persisting as it goes (a
        transaction every ``STEP_CHUNK_S`` simulated seconds, so other writers get a turn)."""
        self.live(run)
        if run.state == "running":
            raise Conflict(f"{run.id} is running; pause it to step it", loc=("id",))
        await self.driver.settled()  # a pause just asked for: its last frame first
        async with run.guard:
            chunk = max(1, round(STEP_CHUNK_S / run.sim.clock.dt))
            left = ticks
            while left > 0 and run.state not in sim_runs.ENDED:
                plan: Plan = [(run, min(left, chunk))]
                left -= min(left, chunk)
                try:
                    # no checkpoint before the step's end: a successor redoing a step whose
                    # answer was never saved starts from the state before it
                    frames = await to_thread.run_sync(self.driver.frames, plan, 0.0, False)
                except SimulationError as exc:  # the model could not go on: the run fails
                    await self.driver.fail(run, str(exc))
                    raise Conflict(str(exc), loc=("id",)) from exc
                for done, frame in frames:
                    if frame is None:
                        await self.driver.end(done)
                # a chunk the database did not take is held: the next write carries it
            if run.state == "created":
                run.state = "paused"
            if run.state not in sim_runs.ENDED:
                await self._save(run, checkpoint=True)
        return run

    async def _save(self, run: SimRun, checkpoint: bool = False) -> None:
        """Save the run's state with the reply to the keyed call in hand, if any."""
        await to_thread.run_sync(self.driver.save_state, run, checkpoint, _ANSWER.get())

    # -- forwarding ------------------------------------------------------------------------

    async def _forward(
        self, run_id: str, op: RunOp, args: dict[str, Any], key: str, leader: str | None
    ) -> Any:
        """Ask the process that leads ``run_id`` (the row names ``leader``, and this process
        could not take its lease) to do ``op``, and wait for its reply."""
        subscription = await self.hub.subscribe(frozenset({REPLY + key}))
        try:
            # answered already (a repeat of a call whose answer was lost on its way)?
            stored = await to_thread.run_sync(self._stored_reply, key) if op in KEYED else None
            entry: Entry | None
            if stored is not None:
                entry = Entry(0, REPLY + key, "reply", stored, utcnow())
            else:
                entry = await self._sent_until_answered(subscription, run_id, op, args, key, leader)
        except TimeoutError:
            raise _NoAnswer(
                f"no process answered for {run_id} within "
                f"{self.settings.sim_forward_timeout_s:g} s (its leader may be changing: "
                f"its row names {leader or 'none'}, and this process could not take it over); "
                "try again"
            ) from None
        finally:
            self.hub.unsubscribe(subscription)
        if entry is None:
            raise Unavailable("this process is shutting down; try again")
        if "error" in entry.data:
            raise rebuilt(entry.data["error"])
        return entry.data.get("ok")

    async def _sent_until_answered(
        self,
        subscription: Subscription,
        run_id: str,
        op: RunOp,
        args: dict[str, Any],
        key: str,
        leader: str | None,
    ) -> Entry | None:
        """Send the call and wait for its reply, up to ``sim_forward_timeout_s``; sent again
        each time the run's row names another leader meanwhile (a process taking the run
        over does not see a call that came before it led the run)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.settings.sim_forward_timeout_s
        while True:
            await to_thread.run_sync(self._emit, CONTROL + run_id, op, {"args": args, "reply": key})
            sent_to = leader
            while sent_to == leader:
                left = deadline - loop.time()
                if left <= 0:
                    raise TimeoutError
                try:
                    return await subscription.get(min(left, LEADER_CHECK_S))
                except TimeoutError:
                    leader = (await to_thread.run_sync(self._row, run_id)).leader

    def _wants_control(self, entry: Entry) -> bool:
        return (
            entry.topic.startswith(CONTROL) and entry.topic[len(CONTROL) :] in self.leadership.led
        )

    def _on_control(self, entry: Entry) -> None:
        task = asyncio.get_running_loop().create_task(self._answer(entry))
        self._answering.add(task)
        task.add_done_callback(self._answering.discard)

    async def _answer(self, entry: Entry) -> None:
        run = self.leadership.led.get(entry.topic[len(CONTROL) :])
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

    def _wants_deleted(self, entry: Entry) -> bool:
        return entry.kind == "state" and entry.data.get("state") == "deleted"

    def _on_deleted(self, entry: Entry) -> None:
        run_id = entry.topic.removeprefix(events.run_topic(""))
        self.leadership.forget(run_id)
        self.driver.forget(run_id)

    # -- inputs from outside ---------------------------------------------------------------

    def _wants_input(self, entry: Entry) -> bool:
        return (
            entry.kind == "nv" and bool(self.leadership.led) and entry.data.get("source") != "sim"
        )

    def _on_input(self, entry: Entry) -> None:
        for node, values in entry.data.get("values", {}).items():
            for run in self.leadership.led.values():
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

    # -- the rows, on a worker thread ------------------------------------------------------

    def _load(self, robot: str) -> tuple[list[NodeSpec], float | None]:
        with self.database.read() as session:
            return robot_specs(session, robot), pose_log.last_t(session, robot)

    def _row(self, run_id: str) -> orm.SimRunRow:
        with self.database.read() as session:
            return sim_runs.get(session, run_id)

    def _rows(self, sites: tuple[str, ...] | None) -> list[orm.SimRunRow]:
        with self.database.read() as session:
            return sim_runs.listing(session, sites)

    def _public_of(self, row: orm.SimRunRow) -> SimPublic:
        run = self.leadership.led.get(row.id)
        if run is not None and run.state in sim_runs.LIVE:
            return run.public()
        return SimPublic.model_validate(row.public)

    def _delete_row(self, n: int) -> None:
        with self.database.write() as session:
            sim_runs.remove(session, n)

    def _stored_reply(self, key: str) -> dict[str, Any] | None:
        with self.database.read() as session:
            return sim_runs.stored_reply(session, REPLY + key)

    def _emit(self, topic: str, kind: str, data: dict[str, Any]) -> None:
        with self.database.write() as session:
            events.emit(session, topic, kind, data)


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
