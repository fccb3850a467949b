"""The simulated LonWorks channel: network variables, their connections, and what they cost.

Every propagated update of an output variable is one packet on a TP/FT-10
channel of 78,125 bit/s; an acknowledged connection adds one acknowledgement
packet per target.  The connections are the ones the nodes' control object
models declare, so rewiring a model rewires the simulation.

A packet's on-wire size is one figure for all packets (a setting).  Its
default, 143 bits, is the one size that fits both of the reference chapter's
centralised-controller measurements (42 packets/s at 7.4 % and 80 packets/s
at 15.1 % of the channel) within half a point; 15 bytes of payload alone would
give 6.5 % for the first.  It stands for preamble, header, CRC and the idle
time a protocol analyser counts.  An acknowledgement carries no data, but
preamble, header and CRC dominate a packet this small, so it costs the same
unless set otherwise.

Deliveries are latched: an update published during tick ``t`` reaches its
targets at the end of ``t``, in (source node, variable) order, so what a block
reads never depends on the order the blocks were stepped in.
"""

from __future__ import annotations

import bisect
from array import array
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from lom.control import ControlModel
from lom.errors import Invalid, NotFound, ReadOnly
from sim_bridge.sim.clock import Clock
from sim_bridge.sim.codec import SIMULATED_TYPES, Scalar

TP_FT10_BIT_RATE = 78_125
DEFAULT_PACKET_BITS = 143
TOOL = "(tool)"
"""The source of writes from outside the network (a lesion set over REST, say)."""


@dataclass(frozen=True, slots=True)
class Channel:
    bit_rate: int = TP_FT10_BIT_RATE
    packet_bits: int = DEFAULT_PACKET_BITS
    ack_bits: int = DEFAULT_PACKET_BITS

    def __post_init__(self) -> None:
        if self.bit_rate <= 0 or self.packet_bits <= 0 or self.ack_bits <= 0:
            raise ValueError("the bit rate and packet sizes must be positive")


@dataclass(slots=True)
class Variable:
    index: int
    node: str
    name: str
    direction: str
    type: str
    acknowledged: bool
    resolution: float
    targets: list[int] = field(default_factory=list)

    @property
    def simulated(self) -> bool:
        return self.type in SIMULATED_TYPES


# the resolution of each scalar type the simulation carries (SNVT raw steps)
_RESOLUTION = {"SNVT_angle_deg": 0.02, "SNVT_count": 1.0, "SNVT_switch": 1.0}


class Bus:
    """Every network variable of the robot, its current value, and the packets sent so far.

    Values are plain scalars inside the simulation (an angle in degrees, a count,
    a switch's state -1, 0 or 1); the bridge turns them into SNVT values.
    """

    def __init__(
        self, controls: Mapping[str, ControlModel], clock: Clock, channel: Channel | None = None
    ) -> None:
        self.clock = clock
        self.channel = channel or Channel()
        self.variables: list[Variable] = []
        self._index: dict[tuple[str, str], int] = {}
        for node in sorted(controls):
            for nv in controls[node].variables():
                self._index[(node, nv.name)] = len(self.variables)
                self.variables.append(
                    Variable(
                        len(self.variables),
                        node,
                        nv.name,
                        nv.direction,
                        nv.type,
                        nv.service == "acknowledged",
                        _RESOLUTION.get(nv.type, 0.0),
                    )
                )
        for node in sorted(controls):
            for nv in controls[node].variables():
                source = self._index[(node, nv.name)]
                for ref in nv.connections:
                    target = self._index.get((ref.node, ref.nv))
                    if target is not None:  # a connection to a node outside the robot
                        self.variables[source].targets.append(target)
        count = len(self.variables)
        # a run starts at power-up: every value at zero, whatever the models last held
        self.values: list[Scalar] = [0.0] * count
        self._sent: list[Scalar | None] = [None] * count
        self._min_send: list[int] = [0] * count
        self._next_send: list[int] = [0] * count
        self._held: list[int] = []  # outputs whose latest value waits for its min send time
        self.woken: set[str] = set()  # nodes an update reached at the end of the last tick
        self._pending: list[tuple[int, Scalar]] = []
        # the packet log: tick, variable (its node is the variable's), 1 for an acknowledgement
        self.log_ticks = array("l")
        self.log_variables = array("l")
        self.log_acks = array("b")

    def index(self, node: str, name: str) -> int:
        found = self._index.get((node, name))
        if found is None:
            raise NotFound(f"node {node!r} has no network variable {name!r}", loc=("nv",))
        return found

    def throttle(self, index: int, seconds: float) -> None:
        """A minimum send time for an output (LonMark's nciMinSendT): updates closer together
        are held back, and the latest goes out when the time is up."""
        self._min_send[index] = self.clock.ticks(seconds) if seconds > 0 else 0

    def publish(self, index: int, value: Scalar, *, always: bool = False) -> None:
        """A node sets one of its outputs; it goes on the wire if its value changed, or
        ``always`` (a trigger repeated, as a Neuron program propagates on every assignment)."""
        v = self.variables[index]
        step = v.resolution
        if step:
            value = round(value / step) * step
        self.values[index] = value
        if value == self._sent[index] and not always:
            return
        if self._min_send[index] and self.clock.tick < self._next_send[index]:
            if index not in self._held:
                self._held.append(index)
            return
        self._send(index, value)

    def write(self, node: str, name: str, value: Scalar) -> None:
        """A write from outside the network (a tool): inputs only, delivered like an update."""
        index = self.index(node, name)
        if self.variables[index].direction != "in":
            raise ReadOnly(f"{name} is an output of {node}; only its node sets it", loc=("nv",))
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise Invalid(f"{name} takes a number", loc=("value",))
        self._record(index, ack=False)
        self._pending.append((index, value))

    def fetch(self, index: int) -> Scalar:
        """Read another node's variable with a network-variable fetch: a request and a
        response on the wire, bound or not."""
        self._record(index, ack=False)
        self._record(index, ack=False)
        return self.values[index]

    def deliver(self) -> None:
        """End of tick: release held outputs that are due, then hand every update to its targets."""
        tick = self.clock.tick
        if self._held:
            due = [i for i in self._held if tick >= self._next_send[i]]
            for i in due:
                self._held.remove(i)
                if self.values[i] != self._sent[i]:
                    self._send(i, self.values[i])
        if not self._pending:
            return
        pending, self._pending = self._pending, []
        pending.sort(key=lambda item: (self.variables[item[0]].node, self.variables[item[0]].name))
        variables, values, woken = self.variables, self.values, self.woken
        for index, value in pending:
            v = variables[index]
            if v.direction == "in":  # a tool's write lands on the input itself
                values[index] = value
                woken.add(v.node)
            for target in v.targets:
                values[target] = value
                woken.add(variables[target].node)

    def _send(self, index: int, value: Scalar) -> None:
        self._sent[index] = value
        self._next_send[index] = self.clock.tick + self._min_send[index]
        v = self.variables[index]
        if not v.targets:
            return  # an unbound output stays on its node
        self._record(index, ack=False)
        if v.acknowledged:
            for _ in v.targets:
                self._record(index, ack=True)
        self._pending.append((index, value))

    def forget_before(self, tick: int) -> int:
        """Drop the packets logged before ``tick`` (a long run keeps a window); how many."""
        cut = bisect.bisect_left(self.log_ticks, tick)  # the log is in tick order
        if cut:
            del self.log_ticks[:cut], self.log_variables[:cut], self.log_acks[:cut]
        return cut

    def to_state(self) -> dict[str, Any]:
        """The values, what was sent and is held or pending, and the packet log, as plain data;
        the variables and their connections are the run's models'."""
        return {
            "values": list(self.values),
            "sent": list(self._sent),
            "min_send": list(self._min_send),
            "next_send": list(self._next_send),
            "held": list(self._held),
            "woken": sorted(self.woken),
            "pending": [[index, value] for index, value in self._pending],
            "log_ticks": self.log_ticks.tolist(),
            "log_variables": self.log_variables.tolist(),
            "log_acks": self.log_acks.tolist(),
        }

    def from_state(self, state: Mapping[str, Any]) -> None:
        """Take back what :meth:`to_state` gave, on a bus built from the same models."""
        count = len(self.variables)
        lists = ("values", "sent", "min_send", "next_send")
        if any(len(state[key]) != count for key in lists):
            raise ValueError(f"the saved bus has not {count} variables")
        self.values = list(state["values"])
        self._sent = list(state["sent"])
        self._min_send = [int(v) for v in state["min_send"]]
        self._next_send = [int(v) for v in state["next_send"]]
        self._held = [int(v) for v in state["held"]]
        self.woken = set(state["woken"])
        self._pending = [(int(index), value) for index, value in state["pending"]]
        self.log_ticks = array("l", state["log_ticks"])
        self.log_variables = array("l", state["log_variables"])
        self.log_acks = array("b", state["log_acks"])

    def _record(self, index: int, *, ack: bool) -> None:
        self.log_ticks.append(self.clock.tick)
        self.log_variables.append(index)
        self.log_acks.append(1 if ack else 0)
