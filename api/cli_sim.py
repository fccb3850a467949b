"""``lom sim``: the chapter's experiments, rerun on the stored robot."""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from api.cli_common import database, err, fail
from lom.errors import LomError

if TYPE_CHECKING:
    from sim_bridge.sim.run import NodeSpec

app = typer.Typer(help="ELMA's simulation, offline.", no_args_is_help=True)


class Experiment(StrEnum):
    gait = "gait"
    bandwidth = "bandwidth"
    learning = "learning"


@app.command()
def experiment(
    which: Annotated[Experiment, typer.Argument(help="gait, bandwidth or learning")],
    json_out: Annotated[Path, typer.Option("--json", help="Where to write the results")],
    report_dir: Annotated[
        Path | None, typer.Option("--report", help="A directory for the Markdown and PNGs")
    ] = None,
    robot: Annotated[str, typer.Option(help="The robot's site")] = "elma",
    seconds: Annotated[
        float, typer.Option(min=10, max=3600, help="Simulated seconds a run (single step: 3x)")
    ] = 60.0,
    seeds: Annotated[int, typer.Option(min=1, max=200, help="Learning: seeds")] = 20,
    steps: Annotated[int, typer.Option(min=50, max=5000, help="Learning: steps a seed")] = 1000,
) -> None:
    """Rerun one of the chapter's experiments and write its JSON (and report)."""
    from sim_bridge import experiments, report
    from sim_bridge.specs import robot_specs

    specs: list[NodeSpec] = []
    if which != Experiment.learning:
        try:
            with database() as opened, opened.read() as session:
                specs = robot_specs(session, robot)
        except LomError as exc:
            fail(exc)
    try:
        if which == Experiment.gait:
            result, footfalls = experiments.gait_runs(lambda: specs, seconds)
            written = report.gait_report(result, footfalls, report_dir) if report_dir else None
        elif which == Experiment.bandwidth:
            result, series = experiments.bandwidth_runs(lambda: specs, seconds)
            written = report.bandwidth_report(result, series, report_dir) if report_dir else None
        else:
            result, learnt = experiments.learning(seeds, steps)
            written = report.learning_report(result, learnt, report_dir) if report_dir else None
    except LomError as exc:
        fail(exc)
    json_out.parent.mkdir(parents=True, exist_ok=True)
    json_out.write_text(json.dumps(result, indent=2) + "\n")
    err.print(f"wrote {json_out}" + (f" and {written}" if written else ""))
