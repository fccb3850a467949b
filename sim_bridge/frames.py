"""One run's share of a frame's transaction, fenced by the name of its leader.

A frame the database does not take (busy, away, late) is not dropped: it is
held, and the run's next frame carries it, merged (:meth:`Batch.merged_into`):
the latest value of each variable (the values are those not yet persisted,
so the newest frame has them all), every pose sample up to
``LOM_SIM_SAMPLES_HELD``, then the older half thinned to every other one, the
bandwidth windows of both, the newest state.  :class:`FrameCounts` says how
many frames were merged, how many samples thinned, and how many frames lost
(held when their run went away unwritten: it should stay 0).
"""

from __future__ import annotations

import bisect
import threading
import time
from dataclasses import dataclass, field
from datetime import timedelta
from typing import Any

from sqlalchemy.orm import Session

from lom.access import SYSTEM
from sim_bridge.sim import codec
from sim_bridge.sim.codec import Scalar
from sim_bridge.sim_run import SimRun, failing
from storage import events, pose_log, sim_runs, values
from storage.config import Settings
from storage.types import utcnow
from storage.values import BOTH, Value


@dataclass
class FrameCounts:
    """This process's frames not written as they were made, since it started."""

    merged: int = 0
    """Frames the database did not take at once, carried by a later frame."""
    samples_thinned: int = 0
    """Pose samples of held frames left out to stay within LOM_SIM_SAMPLES_HELD."""
    lost: int = 0
    """Frames held for a run that went (stopped, moved) before they could be written."""
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def add(self, *, merged: int = 0, thinned: int = 0, lost: int = 0) -> None:
        with self._lock:
            self.merged += merged
            self.samples_thinned += thinned
            self.lost += lost

    def public(self) -> dict[str, int]:
        with self._lock:
            return {
                "frames_merged": self.merged,
                "frames_lost": self.lost,
                "samples_thinned": self.samples_thinned,
            }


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
        columns: dict[str, Any] = {"public": self.public, "updated_at": utcnow()}
        if self.checkpoint is not None:
            columns["checkpoint"] = self.checkpoint
        sim_runs.fenced_update(session, run.n, leader, columns)  # first: a lost run writes nothing
        pose_log.append(session, run.robot, self.samples)
        if self.prune_before is not None:
            pose_log.prune(session, run.robot, self.prune_before)
        topic = events.run_topic(run.id)
        # the wall time it was written (epoch seconds): how late a client hears of a frame
        events.emit(session, topic, "pose", {**self.frame["pose"], "at": time.time()})
        written = values.ingest(
            session,
            [
                Value(node, name, value)
                for node, of in self.changed.items()
                for name, value in of.items()
            ],
            actor=SYSTEM,
            may_set=BOTH,
            source="sim",
            now=utcnow(),
            max_future=timedelta(0),
            deliver=False,  # the simulated channel delivered them
            # the robot: GET /events names the run only to a caller that reaches it
            event_data={"t": self.frame["pose"]["t"], "run": run.id, "robot": run.robot},
        )
        if written.refused:  # its nodes are gone from under it, say: the frame is not written
            raise written.refused[0][1]
        for window in self.frame.get("bandwidth", ()):
            events.emit(session, topic, "bandwidth", window)

    frames: int = 1
    """Frames this batch stands for (more than one once merged)."""

    def merged_into(self, newer: Batch, cap: int) -> tuple[Batch, int]:
        """``newer`` carrying this held batch too; and how many samples were thinned.

        The values, the state and the checkpoint are the newer batch's (its
        values are every one not persisted yet); the samples and bandwidth
        windows of both are kept, within ``cap`` samples.
        """
        samples = self.samples + newer.samples
        thinned = 0
        if len(samples) > cap:
            samples, thinned = thinned_samples(samples, cap)
        prune = [p for p in (self.prune_before, newer.prune_before) if p is not None]
        frame = dict(newer.frame)
        windows = [*self.frame.get("bandwidth", ()), *newer.frame.get("bandwidth", ())]
        if windows:
            frame["bandwidth"] = windows
        return (
            Batch(
                run=newer.run,
                changed=newer.changed,
                marks=newer.marks,
                samples=samples,
                prune_before=max(prune) if prune else None,
                frame=frame,
                public=newer.public,
                checkpoint=newer.checkpoint if newer.checkpoint is not None else self.checkpoint,
                frames=self.frames + newer.frames,
            ),
            thinned,
        )

    def done(self) -> None:
        for i, value in self.marks:
            self.run.persisted[i] = value
        if self.checkpoint is not None:
            self.run.saved_at = time.monotonic()


Sample = tuple[float, str, dict[str, float]]


def thinned_samples(samples: list[Sample], cap: int) -> tuple[list[Sample], int]:
    """``samples`` (in time order) within ``cap``: the older part thinned to every other
    sample time, again while it does not fit; the newest kept whole.  Also how many went."""
    times = sorted({t for t, _, _ in samples})
    per_time = max(1, len(samples) // max(1, len(times)))
    keep_times = set(times)
    older = times[: len(times) // 2]
    while len(keep_times) * per_time > cap and older:
        drop = older[1::2]
        keep_times.difference_update(drop)
        older = older[::2]
        if not drop:
            break
    kept = [s for s in samples if s[0] in keep_times]
    if len(kept) > cap:  # the newest half alone does not fit: keep the newest
        kept = kept[-cap:]
    return kept, len(samples) - len(kept)


# -- composing a frame (on a worker thread, each run under its lock) -----------------------

PRUNE_EVERY_S = 60.0
"""How often (simulated) a run prunes its pose log and packet log."""
PACKET_WINDOW_S = 600.0
"""Simulated seconds of packets a run in the server keeps for its bandwidth reports."""


def step_and_sample(run: SimRun, ticks: int, every: int) -> int:
    """Step up to ``ticks``, stopping every ``every`` ticks to take the legs' angles."""
    sim = run.sim
    with run.lock, failing(run):
        run.apply_inbox()
        left = ticks
        while left > 0:
            if run.pose_next <= sim.clock.tick:
                _sample(run)
                run.pose_next = sim.clock.tick + every
            chunk = min(left, run.pose_next - sim.clock.tick)
            sim.step(chunk)
            left -= chunk
    return ticks


def _sample(run: SimRun) -> None:
    t = run.log_offset_s + run.sim.now
    for leg in run.sim.legs:
        joints = {"alpha": round(leg.alpha.position, 4), "beta": round(leg.beta.position, 4)}
        run.samples.append((t, leg.node, joints))
    run.sampled_to = t


def collect(run: SimRun, settings: Settings, *, checkpoints: bool = True) -> Batch:
    """What a frame writes for ``run``: its changed variables, pose samples, pruning,
    events, its state, and now and then (with ``checkpoints``) its whole model."""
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
            prune_before = run.log_offset_s + sim.now - settings.sim_pose_retention_s
            # the packet log too: a run may go on for days; its bandwidth is of the window
            keep = round(PACKET_WINDOW_S / sim.clock.dt)
            run.log_seen = max(0, run.log_seen - bus.forget_before(sim.clock.tick - keep))
        frame = _events(run, changed)
        saved = None
        if checkpoints and time.monotonic() - run.saved_at >= settings.sim_checkpoint_s:
            saved = run.checkpoint()
        public = run.public_under_lock().model_dump(mode="json")
    return Batch(run, changed, marks, samples, prune_before, frame, public, saved)


def _events(run: SimRun, changed: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The frame's events: poses, changed values, every bandwidth window completed."""
    sim = run.sim
    frame: dict[str, Any] = {
        "pose": {
            "t": sim.now,
            "log_t": run.log_offset_s + sim.now,
            "legs": [leg.model_dump(mode="json") for leg in run.legs_under_lock()],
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
