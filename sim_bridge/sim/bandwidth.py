"""Bandwidth use of a run, from its packet log: per time window, per node, per variable."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim_bridge.sim.fieldbus import Bus


@dataclass(frozen=True, slots=True)
class Window:
    start_s: float
    packets: int
    bits: int
    utilisation_pct: float


@dataclass(frozen=True, slots=True)
class Usage:
    packets: int
    bits: int
    packets_per_s: float
    utilisation_pct: float


@dataclass(frozen=True, slots=True)
class Report:
    """Utilisation is bits over the channel's capacity in the same time, in percent."""

    seconds: float
    window_s: float
    total: Usage
    peak_pct: float
    windows: list[Window]
    by_node: dict[str, Usage]
    by_variable: dict[str, Usage]  # "node/variable"


def report(bus: Bus, window_s: float = 1.0, since_s: float = 0.0) -> Report:
    """Usage from ``since_s`` to now in whole windows of ``window_s`` (the last may be partial).

    ``since_s`` leaves out a warm-up: the packets of a controller settling into its gait.
    A packet counts under the node of its variable (a tool's write, under the node written
    to); the peak is taken over whole windows only.
    """
    if not window_s > 0:
        raise ValueError("a window must be longer than 0 s")
    if not 0 <= since_s <= 1e9:
        raise ValueError("since_s is 0 to 1e9 s")
    clock, channel = bus.clock, bus.channel
    ticks = np.asarray(bus.log_ticks, dtype=np.int64)
    variables = np.asarray(bus.log_variables, dtype=np.int64)
    acks = np.asarray(bus.log_acks, dtype=np.int64)
    start_tick = round(since_s / clock.dt)
    # ticks run from 1: window k holds ticks (start + k * w, start + (k + 1) * w]; a packet
    # logged before the first tick (a tool's write at tick 0) counts in the first window
    keep = (ticks > start_tick) | ((ticks == 0) & (start_tick == 0))
    ticks, variables, acks = ticks[keep], variables[keep], acks[keep]
    bits = np.where(acks == 1, channel.ack_bits, channel.packet_bits)
    seconds = max(clock.tick - start_tick, 0) * clock.dt
    per_window = max(1, round(window_s / clock.dt))
    count = max(1, -(-(clock.tick - start_tick) // per_window))
    slot = np.maximum(ticks - start_tick - 1, 0) // per_window
    window_packets = np.bincount(slot, minlength=count)
    window_bits = np.bincount(slot, weights=bits, minlength=count)
    windows = []
    for k in range(count):
        length = min(per_window, clock.tick - start_tick - k * per_window) * clock.dt
        capacity = channel.bit_rate * length if length > 0 else 1.0
        windows.append(
            Window(
                since_s + k * per_window * clock.dt,
                int(window_packets[k]),
                int(window_bits[k]),
                100.0 * float(window_bits[k]) / capacity,
            )
        )
    full = [w.utilisation_pct for w in windows[: max(1, len(windows) - 1)]]

    def usage(mask: np.ndarray) -> Usage:
        b = int(bits[mask].sum())
        n = int(mask.sum())
        rate = n / seconds if seconds else 0.0
        return Usage(n, b, rate, 100.0 * b / (channel.bit_rate * seconds) if seconds else 0.0)

    nodes = np.array([bus.variables[i].node for i in range(len(bus.variables))] or [""])
    logged_nodes = nodes[variables] if len(variables) else np.zeros(0, dtype=nodes.dtype)
    by_node = {n: usage(logged_nodes == n) for n in sorted(set(logged_nodes.tolist()))}
    by_variable = {}
    for i in sorted(set(variables.tolist())):
        v = bus.variables[i]
        by_variable[f"{v.node}/{v.name}"] = usage(variables == i)
    return Report(
        seconds,
        window_s,
        usage(np.ones(len(ticks), dtype=bool)),
        max(full) if full else 0.0,
        windows,
        by_node,
        by_variable,
    )
