"""The gaits over simulated time: duty factors, phases, support, stability, cycle times."""

import numpy as np
import pytest

from sim_bridge.sim import metrics
from sim_bridge.sim.gaits import GAITS
from tests.sim_bridge.sim.conftest import run

WARMUP_S = 20.0
CONTROLLERS = ["afsm", "cpg-positioning", "cpg-sequencing", "cpg-heartbeat"]
CASES = [(p, c, g) for p in ("genghis", "elma") for c in CONTROLLERS for g in GAITS]


@pytest.fixture(scope="module")
def runs(elma_specs):
    cache = {}

    def get(profile: str, controller: str, gait: str):
        key = (profile, controller, gait)
        if key not in cache:
            seconds = WARMUP_S + (60.0 if gait == "single" else 25.0)
            cache[key] = run(elma_specs, seconds, profile=profile, controller=controller, gait=gait)
        return cache[key]

    return get


@pytest.mark.parametrize(("profile", "controller", "gait"), CASES)
def test_duty_factor_and_support(runs, profile, controller, gait):
    sim = runs(profile, controller, gait)
    measured = metrics.measure(sim, WARMUP_S)

    assert measured.duty_factor == pytest.approx(GAITS[gait].duty_factor, abs=0.02)
    assert measured.min_stance_legs >= GAITS[gait].min_stance  # 3, 4, 5


@pytest.mark.parametrize(("profile", "controller", "gait"), CASES)
def test_the_centre_of_mass_stays_inside_the_support_polygon(runs, profile, controller, gait):
    margins = metrics.stability_margins(runs(profile, controller, gait), WARMUP_S)
    assert margins.min() > metrics.STABILITY_MARGIN_M


@pytest.mark.parametrize("profile", ["genghis", "elma"])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_tripod_groups_are_half_a_cycle_apart(runs, profile, controller):
    measured = metrics.measure(runs(profile, controller, "tripod"), WARMUP_S)
    offs = measured.lift_offs
    cycle = measured.cycle_s
    for group in GAITS["tripod"].groups:
        firsts = [offs[leg][0] for leg in group]
        assert max(firsts) - min(firsts) <= 0.02 * cycle  # a group lifts together
    left, right = offs["l1"][0], offs["r1"][0]
    phase = ((right - left) / cycle) % 1.0
    assert phase == pytest.approx(0.5, abs=0.02)


@pytest.mark.parametrize("gait", ["tripod", "single"])
def test_genghis_cycles_are_2_4_s(runs, gait):
    assert metrics.measure(runs("genghis", "afsm", gait), WARMUP_S).cycle_s == pytest.approx(
        2.4, abs=0.01
    )


@pytest.mark.parametrize(("gait", "cycle_s"), [("tripod", 2.9), ("single", 9.8)])
def test_elma_afsm_cycles_are_the_chapters_within_5_percent(runs, gait, cycle_s):
    measured = metrics.measure(runs("elma", "afsm", gait), WARMUP_S)
    assert measured.cycle_s == pytest.approx(cycle_s, rel=0.05)


def test_single_steps_follow_the_metachronal_wave(runs):
    measured = metrics.measure(runs("genghis", "afsm", "single"), WARMUP_S)
    order = sorted(measured.lift_offs, key=lambda leg: measured.lift_offs[leg][0])
    first = order.index("r3")
    assert (order[first:] + order[:first]) == ["r3", "r2", "r1", "l3", "l2", "l1"]
    gaps = np.diff(sorted(t for times in measured.lift_offs.values() for t in times[:1]))
    assert np.allclose(gaps, 0.4, atol=0.011)  # one leg every 0.4 s
