"""One run's share of a frame's transaction, fenced by the name of its leader."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from sqlalchemy import update
from sqlalchemy.orm import Session

from sim_bridge.sim.codec import Scalar
from sim_bridge.sim_run import SimRun
from storage import events, live, orm, pose_log
from storage.types import utcnow

MAX_SAMPLES_HELD = 50_000
"""Pose samples kept for a database that will not take them; beyond, the oldest are dropped."""


class Fenced(Exception):
    """A run's row names another leader: this process lost the run without knowing."""


def fenced_update(session: Session, run: SimRun, leader: str, values: dict[str, Any]) -> None:
    done = session.execute(
        update(orm.SimRunRow)
        .where(orm.SimRunRow.n == run.n, orm.SimRunRow.leader == leader)
        .values(**values)
        .execution_options(synchronize_session=False)
    )
    if done.rowcount != 1:  # type: ignore[attr-defined]
        raise Fenced(run.id)


@dataclass(slots=True)
class Batch:
    """One run's share of a frame's transaction."""

    run: SimRun
    changed: dict[str, dict[str, Any]]
    marks: list[tuple[int, Scalar]]
    samples: list[tuple[float, str, dict[str, float]]]
    prune_before: float | None
    frame: dict[str, Any]
    public: dict[str, Any]
    checkpoint: bytes | None

    def write(self, session: Session, leader: str) -> None:
        run = self.run
        values: dict[str, Any] = {"public": self.public, "updated_at": utcnow()}
        if self.checkpoint is not None:
            values["checkpoint"] = self.checkpoint
        fenced_update(session, run, leader, values)  # first: a lost run writes nothing
        live.write_values(session, self.changed, utcnow())
        pose_log.append(session, run.robot, self.samples)
        if self.prune_before is not None:
            pose_log.prune(session, run.robot, self.prune_before)
        topic = events.run_topic(run.id)
        # the wall time it was written (epoch seconds): how late a client hears of a frame
        events.emit(session, topic, "pose", {**self.frame["pose"], "at": time.time()})
        t = self.frame["pose"]["t"]
        for node, values_ in self.changed.items():
            events.emit(
                session,
                events.node_topic(node),
                "nv",
                # the robot: GET /events names the run only to a caller that reaches it
                {
                    "t": t,
                    "run": run.id,
                    "robot": run.robot,
                    "values": {node: values_},
                    "source": "sim",
                },
            )
        for window in self.frame.get("bandwidth", ()):
            events.emit(session, topic, "bandwidth", window)

    def done(self) -> None:
        for i, value in self.marks:
            self.run.persisted[i] = value
        if self.checkpoint is not None:
            self.run.saved_at = time.monotonic()

    def restore(self) -> None:
        run = self.run
        with run.lock:
            run.samples[:0] = self.samples
            del run.samples[:-MAX_SAMPLES_HELD]
