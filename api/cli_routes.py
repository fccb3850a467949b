"""``lom route`` and ``lom agent``: routes and searching agents from the command line."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Annotated

import typer
from pydantic import ValidationError
from rich.console import Console

from api.cli_common import database, fail
from lom.errors import LomError, from_validation
from lom.routing.answers import MAX_K
from storage.config import get_settings

if TYPE_CHECKING:
    from lom.agents import AgentPublic, AgentTask
    from lom.routing.answers import Route

agent_app = typer.Typer(help="Send a searching agent into the network.", no_args_is_help=True)
out = Console()


def _say(route: Route, title: str) -> None:
    out.print(f"[bold]{title}[/]: cost {route.cost:g}, {route.hops} hops")
    for i, step in enumerate(route.steps, 1):
        out.print(f"  {i}. {step}")


def route(
    start: Annotated[str, typer.Argument(help="Node to start at")],
    end: Annotated[str, typer.Argument(help="Node to reach")],
    step_free: Annotated[bool, typer.Option("--step-free", help="No stairs")] = False,
    k: Annotated[int, typer.Option("--k", min=1, max=MAX_K, help="The k best routes")] = 1,
    avoid: Annotated[str, typer.Option(help="Edge kinds to avoid, comma-separated")] = "",
    max_hops: Annotated[int | None, typer.Option(min=1)] = None,
    as_json: Annotated[bool, typer.Option("--json", help="The API's answer, as JSON")] = False,
) -> None:
    """The least-difficulty route between two nodes, in words."""
    from lom.routing.search import Constraints
    from storage.runtime import route_search
    from storage.runtime.route_graph import RouteGraph

    kinds = frozenset(a.strip() for a in avoid.split(",") if a.strip())
    with database() as opened:
        graphs = RouteGraph(opened, background=False)  # one search: no landmarks to wait for
        try:
            with opened.read() as session:
                answer = route_search.route(
                    session,
                    graphs,
                    start,
                    end,
                    Constraints(step_free=step_free, avoid=kinds, max_hops=max_hops),
                    k=k,
                )
        except LomError as exc:
            fail(exc)
        finally:
            graphs.close()
    if as_json:
        typer.echo(answer.model_dump_json(indent=2))
        return
    found: list[Route] = [answer, *answer.alternatives]
    for i, one in enumerate(found, 1):
        _say(one, f"Route {i}" if len(found) > 1 else f"{start} to {end}")


def _send(task: AgentTask, as_json: bool) -> None:
    from lom.access import SYSTEM
    from storage.runtime import agents
    from storage.runtime.agents import AgentJobs

    settings = get_settings()
    try:
        with database() as opened:
            jobs = AgentJobs(opened, max_budget=settings.agent_max_budget)
            with opened.write() as session:
                job_id, _ = jobs.submit(session, task, sender=SYSTEM)  # the server's own job
            jobs.start(job_id, task, task.budget or settings.agent_max_budget, reach=SYSTEM.reach)
            with opened.read() as session:
                job = agents.get(session, job_id, SYSTEM)
    except LomError as exc:
        fail(exc)
    _report(job, as_json)


def _report(job: AgentPublic, as_json: bool) -> None:
    if as_json:
        typer.echo(json.dumps(job.model_dump(mode="json"), indent=2))
        return
    out.print(f"agent {job.id}: {job.status} after {job.visits} visits")
    if job.result is not None:
        _say(job.result, f"found at {job.result.found.node}")
    if job.message:
        out.print(job.message)
    if job.status != "done":
        raise typer.Exit(1)


@agent_app.command("locate")
def locate(
    tag: Annotated[str, typer.Argument(help="The tag to find")],
    start: Annotated[str, typer.Option("--from", help="Node the agent starts at")],
    budget: Annotated[int | None, typer.Option(min=1, help="Most node visits")] = None,
    step_free: Annotated[bool, typer.Option("--step-free")] = False,
    as_json: Annotated[bool, typer.Option("--json")] = False,
) -> None:
    """Which node's domain holds TAG, and the way there."""
    _send(_task("locate", start, budget, step_free, tag=tag), as_json)


@agent_app.command("nearest")
def nearest(
    kind: Annotated[str, typer.Argument(help="Static feature kind: telephone, lift, exit ...")],
    start: Annotated[str, typer.Option("--from", help="Node the agent starts at")],
    budget: Annotated[int | None, typer.Option(min=1)] = None,
    step_free: Annotated[bool, typer.Option("--step-free")] = False,
    as_json: Annotated[bool, typer.Option("--json")] = False,
) -> None:
    """The nearest static feature of KIND, and the way there."""
    _send(_task("nearest", start, budget, step_free, kind=kind), as_json)


@agent_app.command("route")
def agent_route(
    end: Annotated[str, typer.Argument(help="Node to reach")],
    start: Annotated[str, typer.Option("--from", help="Node the agent starts at")],
    budget: Annotated[int | None, typer.Option(min=1)] = None,
    step_free: Annotated[bool, typer.Option("--step-free")] = False,
    as_json: Annotated[bool, typer.Option("--json")] = False,
) -> None:
    """An agent's way to END, found node by node."""
    _send(_task("route", start, budget, step_free, to=end), as_json)


def _task(task: str, start: str, budget: int | None, step_free: bool, **target: str) -> AgentTask:
    from lom.agents import AgentTask

    body = {"task": task, "from": start, "budget": budget, "step_free": step_free, **target}
    try:
        return AgentTask.model_validate(body)
    except ValidationError as exc:
        fail(from_validation(exc))
