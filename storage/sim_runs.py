"""Simulation runs' rows: what any process answers for a run, and its leader's fenced writes.

A run lives in the process that leads it (:mod:`sim_bridge.leadership`); its row
says which process that is, its state and public view, and the checkpoint a
successor resumes from.  As :mod:`storage.runtime.agents` keeps the agents' jobs,
this module keeps these rows: every statement on them is here.  Functions
take the caller's session and never commit.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime
from typing import Any, Final

from sqlalchemy import delete, func, select, update
from sqlalchemy.orm import Session

from lom import sims
from lom.errors import Conflict, NotFound, TooMany
from lom.sims import RunState, SimCreate
from storage import events, orm
from storage.types import utcnow

LIVE: Final[tuple[RunState, ...]] = ("created", "running", "paused")
ENDED: Final[tuple[RunState, ...]] = ("stopped", "failed")
CREATING: Final = "lom-create:"
"""With the schema, the key of the transaction lock one creator of runs holds at a time."""


class Fenced(Exception):
    """A run's row names another leader: this process lost the run without knowing."""


def no_run(run_id: str) -> NotFound:
    """What a run that does not exist answers: also a run the caller does not reach."""
    return NotFound(f"no simulation run {run_id!r}", loc=("id",))


def add(
    session: Session,
    request: SimCreate,
    *,
    speed: float | None,
    log_offset_s: float,
    leader: str,
    created_at: datetime,
    max_runs: int,
) -> orm.SimRunRow:
    """A new run's row, led by ``leader``, if there is room for it (flushed, for its key)."""
    if session.get_bind().dialect.name == "postgresql":  # one creator at a time counts
        key = func.hashtext(CREATING + func.current_schema())
        session.execute(select(func.pg_advisory_xact_lock(key)))
    _check_room(session, request.robot, max_runs)
    row = orm.SimRunRow(
        robot=request.robot,
        request=request.model_dump(mode="json"),
        state="created",
        speed=speed,
        log_offset_s=log_offset_s,
        public={},
        leader=leader,
        created_at=created_at,
        updated_at=created_at,
    )
    session.add(row)
    session.flush()
    return row


def _check_room(session: Session, robot: str, max_runs: int) -> None:
    live_rows = session.execute(
        select(orm.SimRunRow.n, orm.SimRunRow.robot, orm.SimRunRow.state).where(
            orm.SimRunRow.state.in_(LIVE)
        )
    ).all()
    if len(live_rows) >= max_runs:
        raise TooMany(
            f"{len(live_rows)} runs exist already, the most this server keeps "
            f"(LOM_SIM_MAX_RUNS); stop or delete one first"
        )
    taken = next((r for r in live_rows if r.robot == robot), None)
    if taken is not None:
        # two runs would write the same nodes' variables and pose log over each other
        raise Conflict(
            f"robot {robot!r} has a run already ({sims.run_id(taken.n)}, {taken.state}); "
            "stop it first",
            loc=("robot",),
        )


def get(session: Session, run_id: str) -> orm.SimRunRow:
    """The run's row, detached from ``session``."""
    n = sims.run_number(run_id)
    row = session.get(orm.SimRunRow, n) if n is not None else None
    if row is None:
        raise no_run(run_id)
    session.expunge(row)
    return row


def listing(session: Session, sites: Sequence[str] | None) -> list[orm.SimRunRow]:
    """Every run's row in number order (of robots in ``sites`` only, if given), detached."""
    query = select(orm.SimRunRow).order_by(orm.SimRunRow.n)
    if sites is not None:
        query = query.where(orm.SimRunRow.robot.in_(sites))
    found = list(session.scalars(query))
    session.expunge_all()
    return found


def remove(session: Session, n: int) -> None:
    """Delete run ``n``'s row; whichever process still holds the ended run lets it go."""
    session.execute(delete(orm.SimRunRow).where(orm.SimRunRow.n == n))
    events.emit(session, events.run_topic(sims.run_id(n)), "state", {"state": "deleted"})


def live_numbers(session: Session) -> list[int]:
    """The numbers of the runs not ended, in order."""
    return list(
        session.scalars(
            select(orm.SimRunRow.n).where(orm.SimRunRow.state.in_(LIVE)).order_by(orm.SimRunRow.n)
        )
    )


def claim(session: Session, n: int) -> orm.SimRunRow | None:
    """Run ``n``'s row locked FOR UPDATE, if it is not ended."""
    row = session.get(orm.SimRunRow, n, with_for_update=True, populate_existing=True)
    return row if row is not None and row.state in LIVE else None


def fail(session: Session, row: orm.SimRunRow, error: str) -> None:
    """End a claimed run as failed, led by nobody, and say so."""
    row.state, row.error, row.leader = "failed", error, None
    row.public = {**row.public, "state": "failed", "error": error}
    row.updated_at = utcnow()
    events.emit(
        session,
        events.run_topic(row.id),
        "state",
        {"state": "failed", "t": row.public.get("sim_time_s"), "error": error},
    )


def fenced_update(session: Session, n: int, leader: str, values: dict[str, Any]) -> None:
    """Write ``values`` to run ``n``'s row if ``leader`` still leads it, else raise
    :class:`Fenced`."""
    done = session.execute(
        update(orm.SimRunRow)
        .where(orm.SimRunRow.n == n, orm.SimRunRow.leader == leader)
        .values(**values)
        .execution_options(synchronize_session=False)
    )
    if done.rowcount != 1:  # type: ignore[attr-defined]
        raise Fenced(sims.run_id(n))


def stored_reply(session: Session, topic: str) -> dict[str, Any] | None:
    """The reply kept on ``topic`` (kind ``reply``; a ``passing`` one is not kept)."""
    found = session.execute(
        select(orm.Event.data).where(orm.Event.topic == topic, orm.Event.kind == "reply").limit(1)
    ).scalar_one_or_none()
    return found if isinstance(found, dict) else None
