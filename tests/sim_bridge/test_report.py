"""The experiments' plots: each labels its axes, has a legend, and draws the chapter's value."""

from __future__ import annotations

import matplotlib.pyplot as plt
import pytest
from matplotlib.axes import Axes

from sim_bridge import experiments, report
from sim_bridge.specs import seed_specs


@pytest.fixture(scope="module")
def gait():
    return experiments.gait_runs(seed_specs, seconds=12)


def labels(ax: Axes) -> list[str]:
    legend = ax.get_legend()
    assert legend is not None, ax.get_title()
    return [text.get_text() for text in legend.get_texts()]


def test_the_footfall_diagram_shows_every_leg_down_and_the_chapters_cycle(gait):
    result, series = gait
    figure = report.gait_figures(series)
    axes = figure.axes
    assert len(axes) == len(result["runs"]) == len(series)
    for ax, run in zip(axes, series, strict=True):
        assert [t.get_text() for t in ax.get_yticklabels()] == ["L1", "L2", "L3", "R1", "R2", "R3"]
        assert ax.get_ylabel() == "leg"
        assert all(run.stances[leg] for leg in run.stances), run  # every foot touched down
        assert "foot down" in labels(ax)
        assert any(label.startswith("measured cycle") for label in labels(ax))
        if run.chapter_cycle_s is None:
            assert "the chapter gives no cycle" in ax.get_title()
        else:
            assert f"chapter's cycle {run.chapter_cycle_s} s" in labels(ax)
    assert axes[-1].get_xlabel() == "time after the warm-up (s)"
    plt.close(figure)


def test_a_tripods_footfalls_alternate_three_legs_against_three(gait):
    _, series = gait
    tripod = next(s for s in series if (s.profile, s.gait) == ("elma", "tripod"))
    middle = tripod.shown_s / 2

    def down(leg: str) -> bool:
        return any(start <= middle < start + length for start, length in tripod.stances[leg])

    on_ground = {leg for leg in tripod.stances if down(leg)}
    assert on_ground in ({"l1", "r2", "l3"}, {"r1", "l2", "r3"}, set(tripod.stances)), on_ground


def test_the_bandwidth_plot_draws_the_chapters_mean_and_peak():
    _, series = experiments.bandwidth_runs(seed_specs, seconds=6)
    figure = report.bandwidth_figures(series)
    afsm, learning = figure.axes
    assert "chapter's mean 3.1 %" in labels(afsm)
    assert "chapter's peak 6.3 %" in labels(afsm)
    assert any(label.startswith("measured mean") for label in labels(afsm))
    assert "the chapter gives no value" in learning.get_title()
    for ax in figure.axes:
        assert ax.get_ylabel() == "channel use (%)"
    assert learning.get_xlabel()
    plt.close(figure)


def test_the_learning_plots_draw_the_chapters_spread_and_label_the_surfaces():
    result, series = experiments.learning(seeds=3, steps=60)
    made = dict(report.learning_figures(result, series))
    top, bottom = made["cycle-time.png"].axes
    assert "mean ± 1 std" in labels(top)
    assert "chapter's std: 0.96 s at step 4, 0.097 s at step 50" in labels(bottom)
    assert "chapter's settling step 50" in labels(bottom)
    assert (top.get_ylabel(), bottom.get_ylabel(), bottom.get_xlabel()) == (
        "step time (s)",
        "std of step time (s)",
        "step",
    )
    surfaces = made["visits-50.png"]
    three_d = [ax for ax in surfaces.axes if ax.name == "3d"]
    bars = [ax for ax in surfaces.axes if ax.name != "3d"]
    assert len(three_d) == 2
    assert len(bars) == 2  # a colour bar each
    for ax in three_d:
        assert ax.get_zlabel() == "visits"
        assert ax.get_xlabel()
        assert ax.get_ylabel()
    for figure in made.values():
        plt.close(figure)
