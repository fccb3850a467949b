"""Searching agents, after ARIADNE: sent into the network, they find their way node by node.

An agent starts at a node and knows only what it carries (the nodes it
has visited, the best cost and way back to each node it has heard of, its
budget) and what the node it is at tells it: the node's own LOM, that is
its exits (its adjacency model, and the two-way edges its neighbours
declared towards it), its static features and the tags in its domain.

It visits nodes cheapest first (Dijkstra's order, each visit one read of
one node), so the first node it visits that satisfies its task is the
nearest such node and the way it carried there is a least-difficulty
route: the same cost as the central search.  A visit costs one unit of
budget; when the budget runs out before the task is done, the agent says
so, as it does when it runs out of wall time (an optional
:class:`~lom.routing.budget.Budget` of seconds, one unit spent a
visit).  Nodes out of service are visited (the agent must read one to
learn that) but never passed through.

A node the reader does not find (deleted since a neighbour named it, or
outside the reach of the token that sent the agent) is no visit: the agent
passes over it as if it had never been named, and lists it nowhere.  An
agent sent by a limited token reads only nodes within its reach, and hears
of no exit out of it, so its trace and result hold none of the others.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated, Any, Final, Literal

from pydantic import Field, model_validator

from lom.errors import OutOfTime
from lom.features import TagId
from lom.routing.answers import Route, RouteLeg, walk
from lom.routing.budget import Budget
from lom.routing.steps import Place
from lom.types import Model, NodeId, Slug, UtcDatetime

TaskName = Literal["route", "locate", "nearest"]
MAX_BUDGET: Final = 10_000_000
"""What the schema allows; LOM_AGENT_MAX_BUDGET (at most this, in practice) is the server's."""
Status = Literal["running", "done", "exhausted", "failed"]


class AgentTask(Model):
    """What an agent is sent to do, where it starts and how far it may go."""

    task: TaskName
    start: Annotated[NodeId, Field(alias="from", description="Node the agent starts at")]
    to: Annotated[NodeId | None, Field(description="route: the node to reach")] = None
    tag: Annotated[TagId | None, Field(description="locate: the tag to find")] = None
    kind: Annotated[
        Slug | None, Field(description="nearest: static feature kind (telephone, lift, exit)")
    ] = None
    budget: Annotated[
        int | None,
        Field(
            ge=1,
            le=MAX_BUDGET,
            description="Most node visits; the server's limit (LOM_AGENT_MAX_BUDGET, at most "
            "this) when left out",
        ),
    ] = None
    step_free: bool = False
    avoid: Annotated[list[Slug], Field(max_length=32)] = Field(default_factory=list)

    @model_validator(mode="after")
    def _target_for_task(self) -> AgentTask:
        needed = {"route": "to", "locate": "tag", "nearest": "kind"}[self.task]
        if getattr(self, needed) is None:
            raise ValueError(f"a {self.task} task needs {needed!r}")
        for other in {"to", "tag", "kind"} - {needed}:
            if getattr(self, other) is not None:
                raise ValueError(f"a {self.task} task takes no {other!r}")
        return self


class Found(Model):
    node: Annotated[str, Field(description="Node where the task was satisfied")]
    tag: str | None = None
    feature: Annotated[dict[str, Any] | None, Field(description="nearest: the feature")] = None


class AgentResult(Route):
    found: Found


class AgentPublic(Model):
    id: str
    status: Status
    task: dict[str, Any]
    budget: int
    visits: Annotated[int, Field(description="Nodes read so far")]
    result: AgentResult | None = None
    message: Annotated[str | None, Field(description="Why it stopped short")] = None
    trace: Annotated[list[str], Field(description="Nodes visited, in order")]
    created_at: UtcDatetime
    updated_at: UtcDatetime
    limited_to_reach: Annotated[
        bool,
        Field(
            description="True when the token that sent it is limited to some nodes (by id "
            "prefix or site): the agent walked only the nodes it reaches, as if no other existed"
        ),
    ] = False


# ---------------------------------------------------------------------- what a node tells


@dataclass(frozen=True, slots=True)
class Exit:
    to: str
    difficulty: float
    kind: str
    step_free: bool
    label: str | None
    declared_by: str
    reversed: bool
    """A neighbour's two-way edge, walked towards that neighbour."""


@dataclass(frozen=True, slots=True)
class NodeView:
    id: str
    name: str
    floor: str | None
    in_service: bool
    exits: list[Exit]
    features: list[dict[str, Any]]
    tags: list[str]


Reader = Callable[[str], NodeView | None]
"""Reads one node's view (None: no such node)."""


# ---------------------------------------------------------------------- the agent


@dataclass
class Outcome:
    status: Status
    visits: int
    trace: list[str]
    result: AgentResult | None = None
    message: str | None = None


@dataclass
class _Carried:
    """The agent's own state, all it takes from node to node."""

    frontier: list[tuple[float, int, str]] = field(default_factory=list)
    best: dict[str, float] = field(default_factory=dict)
    came_by: dict[str, tuple[NodeView, Exit]] = field(default_factory=dict)
    visited: set[str] = field(default_factory=set)
    trace: list[str] = field(default_factory=list)


def run(
    task: AgentTask,
    budget: int,
    read: Reader,
    *,
    progress: Callable[[int, list[str]], None] | None = None,
    every: int = 500,
    clock: Budget | None = None,
) -> Outcome:
    """Send one agent; ``progress(visits, trace)`` is called every ``every`` visits.

    With a ``clock``, each visit spends one unit of it; when its time is up
    (or it is cancelled) the agent stops as exhausted, saying which limit.
    """
    state = _Carried()
    state.best[task.start] = 0.0
    heapq.heappush(state.frontier, (0.0, 0, task.start))
    order = 1
    avoid = set(task.avoid)
    closed: list[str] = []
    """Nodes out of service that held what the agent looks for."""
    while state.frontier:
        cost, _, node_id = heapq.heappop(state.frontier)
        if node_id in state.visited or cost > state.best[node_id]:
            continue
        if len(state.trace) >= budget:
            return Outcome(
                "exhausted",
                len(state.trace),
                state.trace,
                message=f"the budget of {budget} visits ran out before the {task.task} "
                f"task was done; give a larger budget",
            )
        if clock is not None:
            try:
                clock.spend(1)
            except OutOfTime:
                return Outcome(
                    "exhausted",
                    len(state.trace),
                    state.trace,
                    message=f"the agent ran out of time after {clock.seconds:g} s "
                    f"({clock.time_setting}) before the {task.task} task was done; "
                    f"give a smaller budget or a nearer target",
                )
        view = read(node_id)
        state.visited.add(node_id)
        if view is None:
            continue  # gone since a neighbour named it, or out of reach: as never named
        state.trace.append(node_id)
        if progress is not None and len(state.trace) % every == 0:
            progress(len(state.trace), state.trace)
        found = _satisfies(task, view)
        if found is not None and view.in_service:
            return Outcome(
                "done", len(state.trace), state.trace, result=_result(state, view, found)
            )
        if found is not None:
            closed.append(view.id)
            if task.task != "nearest":  # a node and a tag are in one place only
                return Outcome(
                    "failed",
                    len(state.trace),
                    state.trace,
                    message=f"{_what(task)} is at {view.id}, which is out of service",
                )
        if not view.in_service:
            if node_id == task.start:
                return Outcome(
                    "failed", len(state.trace), state.trace, message=f"{node_id} is out of service"
                )
            continue
        for way in view.exits:
            if way.to in state.visited or way.kind in avoid:
                continue
            if task.step_free and not way.step_free:
                continue
            reach = cost + way.difficulty
            if reach < state.best.get(way.to, float("inf")):
                state.best[way.to] = reach
                state.came_by[way.to] = (view, way)
                heapq.heappush(state.frontier, (reach, order, way.to))
                order += 1
    shut = f" (out of service: {', '.join(closed)})" if closed else ""
    return Outcome(
        "failed",
        len(state.trace),
        state.trace,
        message=f"{_what(task)} is not reachable from {task.start}"
        + (" under the constraints" if task.step_free or task.avoid else "")
        + shut,
    )


def _what(task: AgentTask) -> str:
    if task.task == "route":
        return f"node {task.to}"
    if task.task == "locate":
        return f"tag {task.tag}"
    return f"the nearest {task.kind}"


def _satisfies(task: AgentTask, view: NodeView) -> Found | None:
    if task.task == "route":
        return Found(node=view.id) if view.id == task.to else None
    if task.task == "locate":
        return Found(node=view.id, tag=task.tag) if task.tag in view.tags else None
    for feature in view.features:
        if feature["kind"] == task.kind:
            return Found(node=view.id, feature=feature)
    return None


def _result(state: _Carried, end: NodeView, found: Found) -> AgentResult:
    back: list[tuple[NodeView, Exit]] = []
    node = end.id
    while node in state.came_by:
        view, way = state.came_by[node]
        back.append((view, way))
        node = view.id
    back.reverse()
    places = [Place(v.id, v.name, v.floor) for v, _ in back] + [Place(end.id, end.name, end.floor)]
    legs = [
        RouteLeg(
            start=view.id,
            end=way.to,
            kind=way.kind,
            difficulty=way.difficulty,
            step_free=way.step_free,
            label=way.label,
            declared_by=way.declared_by,
        )
        for view, way in back
    ]
    route = walk(places, legs, [way.reversed for _, way in back])
    return AgentResult(**dict(route), found=found)
