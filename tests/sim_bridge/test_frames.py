"""Frames the database did not take: merged into the next, within a bound, counted."""

from __future__ import annotations

from typing import Any

from sim_bridge.frames import Batch, FrameCounts, thinned_samples

LEGS = ("l1", "l2", "l3")


def samples(start: int, count: int) -> list[tuple[float, str, dict[str, float]]]:
    """``count`` sample times from ``start`` (25 a second), one sample per leg each."""
    return [
        ((start + i) / 25, leg, {"alpha": float(i), "beta": 0.0})
        for i in range(count)
        for leg in LEGS
    ]


def batch(run: Any, t: float, n: int, **kw: Any) -> Batch:
    fields: dict[str, Any] = {
        "changed": {"leg": {"nvoAlphaPos": t}},
        "marks": [(0, t)],
        "samples": samples(round(t * 25), n),
        "prune_before": None,
        "frame": {"pose": {"t": t}},
        "public": {"sim_time_s": t},
        "checkpoint": None,
    }
    fields.update(kw)
    return Batch(run=run, **fields)


def test_a_held_frame_is_carried_whole_by_the_next() -> None:
    held = batch(
        None, 1.0, 1, frame={"pose": {"t": 1.0}, "bandwidth": [{"t": 1.0}]}, checkpoint=b"a"
    )
    newer = batch(None, 1.04, 1, prune_before=0.5)
    merged, thinned = held.merged_into(newer, cap=1000)
    assert thinned == 0
    assert merged.frames == 2
    assert merged.samples == held.samples + newer.samples  # every sample, in time order
    assert merged.frame["bandwidth"] == [{"t": 1.0}]  # the held frame's window is not lost
    assert merged.frame["pose"] == {"t": 1.04}  # the newest pose and values
    assert merged.changed == newer.changed
    assert merged.marks == newer.marks
    assert merged.checkpoint == b"a"  # the held one, the newer having none
    assert merged.prune_before == 0.5


def test_past_the_cap_the_older_samples_are_thinned_and_the_newest_kept() -> None:
    many = samples(0, 400)  # 1200 samples
    kept, thinned = thinned_samples(many, cap=900)
    assert len(kept) <= 900
    assert thinned == len(many) - len(kept)
    assert kept[-300:] == many[-300:]  # the newest hundred instants whole
    times = sorted({t for t, _, _ in kept})
    assert times[0] == many[0][0]  # the oldest instants thinned, not cut away
    # each instant kept keeps all its legs
    assert all(sum(1 for t, _, _ in kept if t == x) == len(LEGS) for x in times)


def test_merging_again_and_again_stays_within_the_cap() -> None:
    held = batch(None, 0.0, 50)
    thinned_total = 0
    for i in range(1, 40):
        held, thinned = held.merged_into(batch(None, i * 2.0, 50), cap=600)
        thinned_total += thinned
        assert len(held.samples) <= 600
    assert held.frames == 40
    assert thinned_total + len(held.samples) == 40 * 50 * len(LEGS)


def test_the_counters_say_what_was_merged_and_lost() -> None:
    counts = FrameCounts()
    counts.add(merged=3)
    counts.add(thinned=10, lost=1)
    assert counts.public() == {"frames_merged": 3, "frames_lost": 1, "samples_thinned": 10}
