"""The driver: every running run this process leads, paced against the wall clock.

One driver task serves all of them.  It wakes ``sim_persist_hz`` times a
wall second; on a worker thread it steps each run up to where its speed
says it should be (a run at speed max gets its share of
``MAX_SPEED_BUDGET``), then writes every run's frame in one transaction,
so twenty robots cost one commit, not twenty.  The models never read the
wall clock; only this driver does.

A frame the database did not take (busy, or away for a moment) is held and
merged into the run's next one (:meth:`sim_bridge.frames.Batch.merged_into`),
thinned past ``sim_samples_held`` samples.  A frame that cannot be written
because the run moved to another process (its row is fenced) gives the run
up; one that cannot be written because a node went under it fails that run
alone.  What was merged, thinned or lost is counted (``GET /health``).
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

import anyio
from anyio import to_thread
from sqlalchemy.exc import OperationalError, SQLAlchemyError
from sqlalchemy.orm import Session

from lom.errors import LomError, Unavailable
from sim_bridge.forwarding import REPLY, Answer
from sim_bridge.frames import Batch, FrameCounts, collect, step_and_sample
from sim_bridge.leadership import Leadership
from sim_bridge.sim_run import SimRun, SimulationError
from storage import events, sim_runs
from storage.config import Settings
from storage.db import Database
from storage.types import utcnow

log = logging.getLogger(__name__)

CATCH_UP_S = 45.0
"""The most simulated time one frame steps (enough for speed 1000 at 25 Hz): a run that fell
far behind is paced afresh rather than stalling the server."""
MAX_SPEED_BUDGET = 0.5
"""At speed max, the share of each frame's wall time spent stepping."""
CHUNK_TICKS = 200
"""Ticks stepped under a run's lock at a time: the event loop reads a run between chunks."""
BEHIND_S = 1.0
"""A driver this far behind its frame clock (a slow disk, a busy machine) paces afresh."""

Plan = list[tuple[SimRun, int | None]]
"""Each run to step, and by how many ticks (None: as far as its share of the budget goes)."""
Frames = list[tuple[SimRun, dict[str, Any] | None]]
"""Each run stepped, and its frame (None: the run failed, and says so on the loop)."""


class Driver:
    """Steps and persists the runs ``leadership`` holds; keeps what the database did not take."""

    def __init__(self, database: Database, settings: Settings, leadership: Leadership) -> None:
        self.database = database
        self.settings = settings
        self.leadership = leadership
        self.frame_counts = FrameCounts()
        """This process's frames merged, thinned and lost (GET /health)."""
        self._held: dict[str, Batch] = {}
        """Each run's frames the database has not taken yet, merged into one batch."""
        self._task: asyncio.Task[None] | None = None
        self._idle = asyncio.Event()
        self._idle.set()

    # -- on the event loop -----------------------------------------------------------------

    def drive_soon(self) -> None:
        """Have the driver running: it ends by itself once no run is running."""
        if self._task is None or self._task.done():
            self._task = asyncio.get_running_loop().create_task(self._drive())
            self._task.add_done_callback(self._driver_ended)

    def resume(self, run: SimRun) -> None:
        """Pace ``run`` from now (just taken over, started, or its speed changed), and drive it
        if it runs."""
        run.wall0, run.sim0 = time.monotonic(), run.sim.now
        if run.state == "running":
            self.drive_soon()

    async def settled(self) -> None:
        """Wait for the frame in progress: after it, the driver leaves runs not running alone."""
        if self._task is not None and not self._task.done():
            await self._idle.wait()

    async def fail(self, run: SimRun, error: str) -> None:
        run.state, run.error = "failed", error
        await self.end(run)

    async def end(self, run: SimRun) -> None:
        """Say that ``run`` ended, and let its lease go."""
        try:
            await to_thread.run_sync(self.save_state, run)
        except (Unavailable, OperationalError) as exc:
            log.warning("simulation %s ended but could not say so: %s", run.id, exc)
        await to_thread.run_sync(self.leadership.release, run)

    def forget(self, run_id: str) -> None:
        """A deleted run's held frames are wanted by nobody."""
        self._held.pop(run_id, None)

    def lose(self, run: SimRun) -> None:
        """Count what is held of ``run`` lost: this process writes nothing more of it."""
        held = self._held.pop(run.id, None)
        if held is not None:
            log.warning("simulation %s lost %d frames not yet written", run.id, held.frames)
            self.frame_counts.add(lost=held.frames)

    def _driver_ended(self, task: asyncio.Task[None]) -> None:
        """A driver that died of an unforeseen error fails its runs, visibly, rather than
        leaving them 'running' with nothing driving them."""
        if task.cancelled() or task.exception() is None:
            return
        error = task.exception()
        log.error("the simulation driver stopped: %r", error)
        for run in self.leadership.led.values():
            if run.state == "running":
                asyncio.get_running_loop().create_task(
                    self.fail(run, f"the driver stopped: {error!r}")
                )

    async def _drive(self) -> None:
        period = 1.0 / self.settings.sim_persist_hz
        next_at = time.monotonic()
        while True:
            running = [r for r in self.leadership.led.values() if r.state == "running"]
            if not running:
                return
            plan = self._plan(running, time.monotonic())
            self._idle.clear()
            try:  # the frame is in progress until the runs it ended have said so
                try:
                    frames = await to_thread.run_sync(self.frames, plan, period * MAX_SPEED_BUDGET)
                except SimulationError as exc:  # a model could not go on: it fails, not all
                    await self.fail(exc.run, str(exc))
                    continue
                for run, frame in frames:
                    if frame is None:
                        await self.end(run)
            finally:
                self._idle.set()
            next_at += period
            delay = next_at - time.monotonic()
            if delay < -BEHIND_S:
                next_at = time.monotonic()
                for run in running:
                    run.wall0, run.sim0 = next_at, run.sim.now
                delay = 0.0
            await anyio.sleep(max(0.0, delay))

    @staticmethod
    def _plan(running: list[SimRun], now: float) -> Plan:
        """How far each run steps this frame: to where its speed puts it at ``now``, at
        most ``CATCH_UP_S``; a run at speed max as far as its share of the budget goes."""
        plan: Plan = []
        for run in running:
            if run.speed is None:
                plan.append((run, None))
                continue
            target = run.sim0 + (now - run.wall0) * run.speed
            ticks = round((target - run.sim.now) / run.sim.clock.dt)
            plan.append((run, max(0, min(ticks, round(CATCH_UP_S / run.sim.clock.dt)))))
        return plan

    # -- on a worker thread ----------------------------------------------------------------

    def frames(self, plan: Plan, budget_s: float, checkpoints: bool = True) -> Frames:
        """Step each run of ``plan``, then persist them all in one transaction."""
        fastest = [run for run, ticks in plan if ticks is None]
        share = budget_s / len(fastest) if fastest else 0.0
        for run, ticks in plan:
            if ticks is None:
                deadline = time.perf_counter() + share
                while time.perf_counter() < deadline:
                    self._step_and_sample(run, CHUNK_TICKS)
            else:
                done = 0
                while done < ticks:
                    done += self._step_and_sample(run, min(ticks - done, CHUNK_TICKS))
        pending = [(run, self._collect(run, checkpoints)) for run, _ in plan]
        try:
            with self.database.write() as session:
                for _, batch in pending:
                    batch.write(session, self.leadership.identity)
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

    def save_state(
        self, run: SimRun, checkpoint: bool = False, answer: Answer | None = None
    ) -> None:
        """Write the run's state (and with ``checkpoint``, its whole model) and say so; with
        ``answer``, the reply to the call in hand too (its effect and its answer commit
        together).  Raises Unavailable if the run moved to another process meanwhile."""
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
                sim_runs.fenced_update(session, run.n, self.leadership.identity, values)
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
            self.leadership.abandon(run, "another process leads it")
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

    def flush_held(self) -> None:
        """At shutdown: write what is held, or count it lost."""
        for run_id, held in list(self._held.items()):
            try:
                with self.database.write() as session:
                    held.write(session, self.leadership.identity)
            except (LomError, SQLAlchemyError, sim_runs.Fenced) as exc:
                log.warning(
                    "simulation %s lost %d frames at shutdown: %s", run_id, held.frames, exc
                )
                self.frame_counts.add(lost=held.frames)
            else:
                held.done()
            self._held.pop(run_id, None)

    def _frames_apart(self, pending: list[tuple[SimRun, Batch]]) -> Frames:
        """A write failed for some run (a node deleted or rewired under it, a run another
        process took): persist each on its own, and give up only the runs that cannot be."""
        out: Frames = []
        for run, batch in pending:
            try:
                with self.database.write() as session:
                    batch.write(session, self.leadership.identity)
            except OperationalError as exc:  # busy after all: the next frame carries it
                log.warning("simulation %s could not persist (held): %s", run.id, exc)
                self._hold(batch)
                out.append((run, batch.frame))
                continue
            except sim_runs.Fenced:
                self._held[run.id] = batch  # counted lost with the run
                self.leadership.abandon(run, "another process leads it")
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

    def _write_held(self, session: Session, held: Batch) -> bool:
        """Write ``held`` in a savepoint of ``session``; whether it could be (if not, because
        a node went under the run, its frames are counted lost)."""
        try:
            with events.savepoint(session):  # its events go with it
                held.write(session, self.leadership.identity)
        except LomError as exc:
            log.warning("simulation %s lost %d frames: %s", held.run.id, held.frames, exc.message)
            self.frame_counts.add(lost=held.frames)
            return False
        return True

    def _hold(self, batch: Batch) -> None:
        """Keep a batch the database did not take, for the run's next frame to carry."""
        self._held[batch.run.id] = batch
        self.frame_counts.add(merged=1)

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
