"""An experiment's Markdown report with its PNG plots, next to the chapter's figures."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: no display on a server
import matplotlib.pyplot as plt
import numpy as np

from sim_bridge.experiments import (
    SURFACE_STEPS,
    BandwidthSeries,
    LearningSeries,
    mean_by_step,
)
from sim_bridge.sim.learning import TILES

DPI = 100


def _table(rows: list[dict[str, Any]], columns: list[str]) -> str:
    def cell(value: Any) -> str:
        return "n/a" if value is None else f"{value}"

    head = "| " + " | ".join(columns) + " |\n|" + "---|" * len(columns) + "\n"
    return head + "".join("| " + " | ".join(cell(r[c]) for c in columns) + " |\n" for r in rows)


def gait_report(result: dict[str, Any], out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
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
        "(tripod 2.9 s, single step 9.8 s).\n\n" + _table(result["runs"], columns)
    )
    path = out / "gait.md"
    path.write_text(text)
    return path


def bandwidth_report(result: dict[str, Any], series: list[BandwidthSeries], out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    figure, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, (controller, gait, figure_name) in zip(
        axes,
        [("afsm", "single", "Figure 4-7"), ("learning", "tripod", "Figure 4-8")],
        strict=True,
    ):
        for s in series:
            if s.controller == controller and s.gait == gait:
                ax.step(s.window_start_s, s.utilisation_pct, where="post", label=controller)
        ax.set_ylabel("channel use (%)")
        ax.set_title(f"{controller}, {gait} gait (cf. the chapter's {figure_name})")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("simulated time (s), 1-s windows")
    figure.tight_layout()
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


def learning_report(result: dict[str, Any], series: LearningSeries, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    steps = np.arange(1, len(series.step_s[0]) + 1)
    runs = np.array(series.step_s)
    figure, ax = plt.subplots(figsize=(9, 4))
    ax.plot(steps, mean_by_step(series.step_s), label="mean over seeds")
    ax.fill_between(
        steps, runs.mean(axis=0) - runs.std(axis=0), runs.mean(axis=0) + runs.std(axis=0), alpha=0.3
    )
    ax.set_xscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("step time (s)")
    ax.set_title(f"Step time against step, {len(runs)} seeds (cf. the chapter's Figure 4-6)")
    ax.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(out / "cycle-time.png", dpi=DPI)
    plt.close(figure)
    images = []
    grid = np.arange(TILES)
    for step in SURFACE_STEPS:
        if step not in series.surfaces:
            continue
        figure = plt.figure(figsize=(10, 4))
        for k, phase in enumerate(("retract", "protract")):
            ax3 = figure.add_subplot(1, 2, k + 1, projection="3d")
            visits = np.array(series.surfaces[step][phase], dtype=float)
            x, y = np.meshgrid(grid, grid, indexing="ij")
            ax3.plot_surface(x, y, visits, cmap="viridis")
            ax3.set_xlabel("column (rear to front)")
            ax3.set_ylabel("row (ground up)")
            ax3.set_title(f"{phase}, after {step} step{'s' if step > 1 else ''}")
        figure.tight_layout()
        name = f"visits-{step}.png"
        figure.savefig(out / name, dpi=DPI)
        plt.close(figure)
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
