"""An experiment's Markdown report with its PNG plots, next to the chapter's figures.

Each plot is built by a ``*_figures`` function (tested for what it draws) and
written by the matching ``*_report``.  Every plot labels its axes, has a
legend, and draws the chapter's value beside the measured one (or says in its
title that the chapter gives none).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: no display on a server
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from sim_bridge.experiments import (
    BANDWIDTH_CHAPTER,
    SURFACE_STEPS,
    BandwidthSeries,
    GaitSeries,
    LearningSeries,
    mean_by_step,
)
from sim_bridge.sim.learning import TILES

DPI = 100
BESIDE: dict[str, Any] = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": "small"}
"""A legend to the right of its axes, where it hides no data."""


def _table(rows: list[dict[str, Any]], columns: list[str]) -> str:
    def cell(value: Any) -> str:
        return "n/a" if value is None else f"{value}"

    head = "| " + " | ".join(columns) + " |\n|" + "---|" * len(columns) + "\n"
    return head + "".join("| " + " | ".join(cell(r[c]) for c in columns) + " |\n" for r in rows)


def gait_figures(series: list[GaitSeries]) -> Figure:
    """A footfall diagram per run: legs against time, a bar while the foot is down, with the
    measured cycle and the chapter's marked from the first lift-off shown."""
    figure, axes = plt.subplots(len(series), 1, figsize=(11, 1.9 * len(series)), squeeze=False)
    for ax, run in zip(axes[:, 0], series, strict=True):
        legs = list(run.stances)
        for row, leg in enumerate(legs):
            ax.broken_barh(
                run.stances[leg],
                (row - 0.35, 0.7),
                color="tab:blue",
                label="foot down" if row == 0 else None,
            )
        ax.set_yticks(range(len(legs)), [leg.upper() for leg in legs])
        ax.set_ylim(-0.7, len(legs) - 0.3)
        ax.set_xlim(0, run.shown_s)
        ax.set_ylabel("leg")
        start = min(
            (spans[0][0] + spans[0][1] for spans in run.stances.values() if spans), default=0.0
        )
        ax.axvline(
            start + run.cycle_s, color="tab:green", label=f"measured cycle {run.cycle_s:.2f} s"
        )
        if run.chapter_cycle_s is None:
            chapter = "the chapter gives no cycle"
        else:
            ax.axvline(
                start + run.chapter_cycle_s,
                color="tab:red",
                linestyle="--",
                label=f"chapter's cycle {run.chapter_cycle_s} s",
            )
            chapter = f"chapter {run.chapter_cycle_s} s"
        ax.axvline(start, color="grey", linewidth=0.8)
        ax.set_title(f"{run.profile}, {run.gait} gait: cycle {run.cycle_s:.2f} s ({chapter})")
        ax.legend(**BESIDE)
    axes[-1, 0].set_xlabel("time after the warm-up (s)")
    figure.tight_layout()
    return figure


def gait_report(result: dict[str, Any], series: list[GaitSeries], out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    figure = gait_figures(series)
    figure.savefig(out / "footfall.png", dpi=DPI)
    plt.close(figure)
    columns = [
        "profile",
        "gait",
        "cycle_s",
        "chapter_cycle_s",
        "duty_factor",
        "chapter_duty_factor",
        "min_stance_legs",
        "chapter_min_stance_legs",
    ]
    text = (
        "# Gaits (AFSM controller)\n\n"
        "Measured from the ground-contact record after a 20 s warm-up; the chapter's "
        "cycle times are Brooks' for Genghis (2.4 s) and section 4.5.1's for ELMA "
        "(tripod 2.9 s, single step 9.8 s).\n\n"
        + _table(result["runs"], columns)
        + "\n![Footfalls: each leg's time on the ground](footfall.png)\n"
    )
    path = out / "gait.md"
    path.write_text(text)
    return path


def bandwidth_figures(series: list[BandwidthSeries]) -> Figure:
    """Channel use over time for the AFSM (single step) and the learning controller, with
    the measured mean and the chapter's mean and peak where it gives them."""
    figure, axes = plt.subplots(2, 1, figsize=(11, 6), sharex=True)
    for ax, (controller, gait, figure_name) in zip(
        axes,
        [("afsm", "single", "Figure 4-7"), ("learning", "tripod", "Figure 4-8")],
        strict=True,
    ):
        for s in series:
            if s.controller == controller and s.gait == gait:
                ax.step(
                    s.window_start_s, s.utilisation_pct, where="post", label="measured, 1-s windows"
                )
                mean = float(np.mean(s.utilisation_pct)) if s.utilisation_pct else 0.0
                ax.axhline(mean, color="tab:green", label=f"measured mean {mean:.2f} %")
        _, chapter_mean, chapter_peak = BANDWIDTH_CHAPTER.get((controller, gait), (None,) * 3)
        given = []
        for what, value, style in (("mean", chapter_mean, "--"), ("peak", chapter_peak, ":")):
            if value is not None:
                ax.axhline(
                    value, color="tab:red", linestyle=style, label=f"chapter's {what} {value} %"
                )
                given.append(f"{what} {value} %")
        chapter = "chapter: " + ", ".join(given) if given else "the chapter gives no value"
        ax.set_ylabel("channel use (%)")
        ax.set_title(f"{controller}, {gait} gait (cf. the chapter's {figure_name}; {chapter})")
        ax.grid(alpha=0.3)
        ax.legend(**BESIDE)
    axes[-1].set_xlabel("simulated time (s), 1-s windows")
    figure.tight_layout()
    return figure


def bandwidth_report(result: dict[str, Any], series: list[BandwidthSeries], out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    figure = bandwidth_figures(series)
    figure.savefig(out / "bandwidth.png", dpi=DPI)
    plt.close(figure)
    columns = [
        "controller",
        "gait",
        "packets_per_s",
        "chapter_packets_per_s",
        "utilisation_pct",
        "chapter_utilisation_pct",
        "peak_pct",
        "chapter_peak_pct",
    ]
    text = (
        "# Bandwidth (ELMA profile, TP/FT-10 at 78,125 bit/s, 143 bits a packet)\n\n"
        + _table(result["runs"], columns)
        + "\n![Channel use over time](bandwidth.png)\n"
    )
    path = out / "bandwidth.md"
    path.write_text(text)
    return path


def learning_figures(result: dict[str, Any], series: LearningSeries) -> list[tuple[str, Figure]]:
    """The step times (mean and spread over seeds, with the chapter's spread at steps 4 and
    50 and its settling step), and the visit surfaces of one leg, each with its colour bar
    (the chapter's Figures 4-4 and 4-5 give no numbers to draw)."""
    steps = np.arange(1, len(series.step_s[0]) + 1)
    runs = np.array(series.step_s)
    mean, spread = runs.mean(axis=0), runs.std(axis=0)
    figure, (top, bottom) = plt.subplots(2, 1, figsize=(12, 7), sharex=True)
    top.plot(steps, mean_by_step(series.step_s), label="mean over seeds")
    top.fill_between(steps, mean - spread, mean + spread, alpha=0.3, label="mean ± 1 std")
    top.set_ylabel("step time (s)")
    top.set_title(f"Step time against step, {len(runs)} seeds (cf. the chapter's Figure 4-6)")
    bottom.plot(steps, spread, label="measured std over seeds")
    chapter = {int(k): v for k, v in result["chapter_cycle_std_by_step"].items()}
    bottom.plot(
        list(chapter),
        list(chapter.values()),
        "x",
        color="tab:red",
        markersize=9,
        label="chapter's std: " + ", ".join(f"{v} s at step {k}" for k, v in chapter.items()),
    )
    settled, chapter_settled = result["median_settle_step"], result["chapter_median_settle_step"]
    for ax in (top, bottom):
        ax.axvline(settled, color="tab:green", label=f"measured median settling step {settled}")
        ax.axvline(
            chapter_settled,
            color="tab:red",
            linestyle="--",
            label=f"chapter's settling step {chapter_settled}",
        )
        ax.set_xscale("log")
        ax.grid(alpha=0.3)
        ax.legend(**BESIDE)
    bottom.set_ylabel("std of step time (s)")
    bottom.set_xlabel("step")
    figure.tight_layout()
    made = [("cycle-time.png", figure)]
    grid = np.arange(TILES)
    for step in SURFACE_STEPS:
        if step not in series.surfaces:
            continue
        figure = plt.figure(figsize=(11, 4))
        for k, phase in enumerate(("retract", "protract")):
            ax3 = figure.add_subplot(1, 2, k + 1, projection="3d")
            visits = np.array(series.surfaces[step][phase], dtype=float)
            x, y = np.meshgrid(grid, grid, indexing="ij")
            surface = ax3.plot_surface(x, y, visits, cmap="viridis")
            ax3.set_xlabel("column (rear to front)")
            ax3.set_ylabel("row (ground up)")
            ax3.set_zlabel("visits")
            ax3.set_title(f"{phase}, after {step} step{'s' if step > 1 else ''}")
            figure.colorbar(
                surface, ax=ax3, shrink=0.6, pad=0.18, label="visits (faces: mean of corners)"
            )
        made.append((f"visits-{step}.png", figure))
    return made


def learning_report(result: dict[str, Any], series: LearningSeries, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    images = []
    for name, figure in learning_figures(result, series):
        figure.savefig(out / name, dpi=DPI)
        plt.close(figure)
        if name.startswith("visits-"):
            step = name.removeprefix("visits-").removesuffix(".png")
            images.append(f"![Visit counts after {step} steps]({name})")
    spread = result["cycle_std_by_step"]
    chapter = result["chapter_cycle_std_by_step"]
    rows = [{"step": k, "std_s": v, "chapter_std_s": chapter.get(k)} for k, v in spread.items()]
    text = (
        "# Learnt leg paths\n\n"
        "A probability-update scheme with a fixed critic (section 4.4), not Watkins' "
        "Q-learning.  Step times come from the brain's 18 Hz step-interval generator.\n\n"
        + _table(rows, ["step", "std_s", "chapter_std_s"])
        + f"\nMedian settling step: {result['median_settle_step']} "
        f"(the chapter: about {result['chapter_median_settle_step']}; Kirchner's Sir Arthur: "
        "80, unverified).\n\n![Step time against step](cycle-time.png)\n\n"
        "Visit counts of one leg's workspaces (cf. the chapter's Figures 4-4 and 4-5):\n\n"
        + "\n\n".join(images)
        + "\n"
    )
    path = out / "learning.md"
    path.write_text(text)
    return path
