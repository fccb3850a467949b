"""Which process leads each run, and how a run changes leader.

Exactly one process leads a live run: the one holding its lease
(storage.runtime.leases), taken when it makes the run or takes it over.  The leader
keeps the model in memory; every other process reaches it through the event
log (sim_bridge.forwarding).  Every ``sim_claim_s`` each process checks its
own leases (a broken lease connection loses them all) and looks for live runs
nobody leads: when a leader dies its lease frees, and the first process to
take it rebuilds the run from the row's last saved state, drops the pose
samples taken after it, and feeds the model the inputs written since.  The
row names its leader, and a frame's write is fenced on that name
(storage.sim_runs.fenced_update), so a process that lost its lease without
knowing cannot write over its successor.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import secrets
import socket
import time
from collections.abc import Callable

import anyio
from pydantic import ValidationError
from sqlalchemy.exc import IntegrityError, OperationalError

from lom.errors import Conflict, LomError, Unavailable
from lom.sims import SimCreate, run_id
from sim_bridge.sim import codec
from sim_bridge.sim.run import NodeSpec
from sim_bridge.sim_run import SimRun
from sim_bridge.specs import robot_specs
from storage import events, pose_log, sim_runs, values
from storage.config import Settings
from storage.db import Database
from storage.runtime.leases import Leases
from storage.runtime.waited import run_to_end
from storage.types import utcnow

log = logging.getLogger(__name__)


class Leadership:
    """The runs this process leads (``led``), and the claims that make it lead more.

    ``resumed`` is told of each run taken over, ``dropped`` of each run given up.
    """

    def __init__(
        self,
        database: Database,
        settings: Settings,
        *,
        resumed: Callable[[SimRun], None],
        dropped: Callable[[SimRun], None],
    ) -> None:
        self.database = database
        self.settings = settings
        self.leases = Leases(settings.database_url)
        self.identity = f"{socket.gethostname()}:{os.getpid()}:{secrets.token_hex(3)}"
        self.led: dict[str, SimRun] = {}
        """The runs this process leads, and those that ended here."""
        self._resumed = resumed
        self._dropped = dropped
        self._taking = asyncio.Lock()
        self._claimer: asyncio.Task[None] | None = None

    async def start(self) -> None:
        """Lead the runs nobody leads, now and every ``sim_claim_s``."""
        await self.claim_once()  # runs left by a process that went while none served
        self._claimer = asyncio.get_running_loop().create_task(self._claim_forever())

    async def stop_claiming(self) -> None:
        """Claim nothing more, once a claim under way has ended: its worker thread holds a
        connection, which must be back before the database is disposed of."""
        if self._claimer is not None:
            self._claimer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._claimer
            self._claimer = None

    def close(self) -> None:
        """Let every lease go (the process is going: its runs stay live for the next)."""
        self.leases.close()

    def release(self, run: SimRun) -> None:
        """Let ``run``'s lease go: it ended, and nobody need lead it (on a worker thread)."""
        self.leases.release(run.n)

    def forget(self, run_id: str) -> None:
        """``run_id`` is deleted: nothing of it stays here."""
        self.led.pop(run_id, None)

    async def claim_once(self) -> None:
        """Give up the runs whose lease this process lost; take those nobody leads."""
        healthy = await run_to_end(self.leases.healthy)
        held = self.leases.held()
        for run in list(self.led.values()):
            if run.state in sim_runs.LIVE and (not healthy or run.n not in held):
                self.abandon(run, "its lease was lost")
        for n in await run_to_end(self._unled):
            await self.lead_now(n)

    async def lead_now(self, n: int) -> SimRun | None:
        """Take run ``n`` if no process holds its lease (its leader just died, say), rather
        than forward a call to nobody; the run, or None if another process leads it."""
        async with self._taking:  # one take-over at a time: a run is never made twice
            if (held := self.led.get(run_id(n))) is not None:
                return held
            if not await run_to_end(self.leases.acquire, n):
                return None
            try:
                taken = await run_to_end(self._take_over, n)
            except BaseException:  # the database went, say: the next claim tries again
                await run_to_end(self.leases.release, n)
                raise
            if taken is None:
                await run_to_end(self.leases.release, n)
                return None
            self.led[taken.id] = taken
        log.info("%s now leads %s, from t=%.2f s", self.identity, taken.id, taken.sim.now)
        self._resumed(taken)
        return taken

    def abandon(self, run: SimRun, why: str) -> None:
        """Stop leading a run another process may lead now; write nothing more of it."""
        log.warning("%s no longer leads %s: %s", self.identity, run.id, why)
        self.led.pop(run.id, None)
        self._dropped(run)

    def lead_new(self, request: SimCreate, specs: list[NodeSpec], last_t: float | None) -> SimRun:
        """Add a run of ``request`` led by this process (on a worker thread), checked in one
        transaction: two processes cannot both take the last place, nor both start a run
        of one robot.  Its t = 0 falls just after ``last_t`` on the robot's pose log."""
        run = SimRun.fresh(
            request,
            specs,
            log_offset_s=0.0 if last_t is None else float(last_t) + 1.0,
            created_at=utcnow(),
        )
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
        self.led[run.id] = run
        return run

    async def _claim_forever(self) -> None:
        while True:
            await anyio.sleep(self.settings.sim_claim_s)
            try:
                await self.claim_once()
            except (OperationalError, OSError, Unavailable) as exc:
                log.warning("runs could not be claimed: %s", exc)

    def _unled(self) -> list[int]:
        with self.database.read() as session:
            live_runs = sim_runs.live_numbers(session)
        return [n for n in live_runs if run_id(n) not in self.led]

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
                    run = SimRun.fresh(
                        SimCreate.model_validate(row.request),
                        specs,
                        log_offset_s=row.log_offset_s,
                        created_at=row.created_at,
                        id=row.id,
                        n=n,
                    )
                    run.state = row.state  # it may have started, never stepped
                    run.speed = row.speed
                else:
                    run = SimRun.restored(row)
            except (LomError, ValidationError) as exc:
                # its robot is gone, or its request no longer valid: the run ends, claims go on
                log.warning("%s cannot be led again: %s", row.id, exc)
                sim_runs.fail(session, row, f"cannot be resumed: {exc}")
                return None
            pose_log.drop_after(session, row.robot, run.sampled_to)
            bus = run.sim.bus
            wanted = [v for v in bus.variables if v.simulated and v.direction == "in"]
            for i, value in values.current(session, [(v.node, v.name) for v in wanted]):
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
