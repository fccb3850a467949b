"""A run as a whole: bandwidth against the chapter, determinism, lesions, swapped models."""

import itertools

import numpy as np
import pytest

from lom.errors import Invalid, ReadOnly
from sim_bridge.sim import bandwidth, metrics
from sim_bridge.sim.legs import DOWN
from sim_bridge.sim.run import RunConfig, Simulation
from tests.sim_bridge.sim.conftest import run, specs

WARMUP_S = 20.0


@pytest.mark.parametrize(
    ("gait", "packets_per_s", "utilisation_pct"), [("single", 42, 7.4), ("tripod", 80, 15.1)]
)
def test_centralised_positioning_uses_the_chapters_bandwidth(
    elma_specs, gait, packets_per_s, utilisation_pct
):
    sim = run(elma_specs, WARMUP_S + 60, controller="cpg-positioning", gait=gait)
    used = bandwidth.report(sim.bus, 1.0, since_s=WARMUP_S).total

    assert used.packets_per_s == pytest.approx(packets_per_s, rel=0.10)
    assert used.utilisation_pct == pytest.approx(utilisation_pct, abs=0.5)


def test_the_afsm_uses_about_the_chapters_bandwidth(elma_specs):
    """Its Figure 4-7, the single-step gait: 3.1 % on average, peaks of 6.3 %."""
    sim = run(elma_specs, WARMUP_S + 60, controller="afsm", gait="single")
    used = bandwidth.report(sim.bus, 1.0, since_s=WARMUP_S)

    assert used.total.utilisation_pct == pytest.approx(3.1, abs=0.5)
    assert used.peak_pct == pytest.approx(6.3, abs=1.2)
    positioning = run(elma_specs, WARMUP_S + 60, controller="cpg-positioning", gait="single")
    # about half the centralised controller's, as the chapter found
    ratio = (
        used.total.utilisation_pct
        / bandwidth.report(positioning.bus, 1.0, WARMUP_S).total.utilisation_pct
    )
    assert 0.3 < ratio < 0.6


def test_packets_come_from_the_runs_events(elma_specs):
    sim = run(elma_specs, 30, controller="afsm", gait="tripod")
    used = bandwidth.report(sim.bus, 1.0)
    triggers = sum(u.packets for name, u in used.by_variable.items() if "nvoTrigger" in name)
    # every lift and every release of a leg is one trigger packet
    assert triggers == 2 * 3 * sim.brain.triggers - (3 if sim.brain.phase == "holding" else 0)
    assert used.total.packets == len(sim.bus.log_ticks)


def test_the_same_seed_gives_the_same_log_and_record(elma_specs):
    one = run(elma_specs, 15, controller="afsm", gait="tripod", seed=7)
    two = run(elma_specs, 15, controller="afsm", gait="tripod", seed=7)
    assert bytes(one.bus.log_ticks) == bytes(two.bus.log_ticks)
    assert bytes(one.bus.log_variables) == bytes(two.bus.log_variables)
    assert np.array_equal(metrics.angles(one), metrics.angles(two))
    assert np.array_equal(metrics.contacts(one), metrics.contacts(two))


def _lesioned(elma_specs, profile: str, state: int) -> tuple[Simulation, int]:
    sim = run(elma_specs, WARMUP_S, profile=profile, controller="afsm", gait="tripod")
    sim.bus.write("elma-leg-l1", "nviGroundOvr", state)
    at = sim.clock.tick
    sim.run_for(20)
    return sim, at


def test_a_leg_that_never_feels_the_ground_stops_elmas_sequencer(elma_specs):
    sim, at = _lesioned(elma_specs, "elma", 0)
    down = metrics.contacts(sim)
    later = at + round(5 / sim.clock.dt)
    # the sequencer waits for L1 to report itself down, which it never does
    assert not (down[later:-1] & ~down[later + 1 :]).any()
    assert sim.legs[0].state == DOWN
    assert sim.legs[0].alpha.position == sim.profile.advance_deg  # alpha advance never stops


def test_under_a_timer_the_others_walk_on_and_the_lesioned_leg_stays_forward(elma_specs):
    sim, at = _lesioned(elma_specs, "genghis", 0)
    posed = metrics.angles(sim)
    assert np.all(posed[at + 100 :, 0, 0] == sim.profile.advance_deg)
    down = metrics.contacts(sim)
    lifts = (down[at:-1] & ~down[at + 1 :]).sum(axis=0)
    assert lifts[0] == 0
    assert (lifts[1:] >= 7).all()  # 20 s of 2.4 s cycles for the other five


def test_a_leg_that_always_feels_the_ground_lifts_but_never_advances(elma_specs):
    sim, at = _lesioned(elma_specs, "elma", 1)
    posed = metrics.angles(sim)
    l1 = posed[at + 100 :, 0]
    assert l1[:, 1].max() == sim.profile.lift_deg  # the up-leg trigger still lifts it
    assert l1[:, 0].max() <= posed[at, 0, 0]  # alpha advance never takes over from balance


def test_a_write_to_an_output_is_refused_and_the_run_goes_on(elma_specs):
    sim = run(elma_specs, 5)
    before = metrics.angles(sim)
    with pytest.raises(ReadOnly):
        sim.bus.write("elma-leg-l1", "nvoAlphaPos", 3.0)
    sim.run_for(5)
    after = metrics.angles(sim)
    assert np.array_equal(after[: len(before)], before)
    assert len(after) == 2 * len(before)
    assert not np.array_equal(after[len(before) :: 100], after[len(before) :: 100][:1])


def test_swapping_the_performance_model_swaps_the_behaviour(elma_specs):
    """Legs whose artefact gives a slower servo walk slower: behaviour comes from the model."""

    def slower(document: dict) -> None:
        for block in document["blocks"]:
            if block["kind"] == "servo-slew":
                block["parameters"]["slew_deg_s"] = 30.0

    normal = metrics.measure(run(elma_specs, 60, gait="tripod"), WARMUP_S)
    slow = metrics.measure(run(specs(slower), 60, gait="tripod"), WARMUP_S)
    assert slow.cycle_s > normal.cycle_s + 0.3  # lowering 20 degrees takes 0.33 s longer


def test_a_model_without_the_blocks_a_controller_needs_is_refused():
    def no_contact(document: dict) -> None:
        document["blocks"] = [b for b in document["blocks"] if b["kind"] != "ground-contact"]

    with pytest.raises(Invalid, match="ground-contact"):
        Simulation(RunConfig(), specs(no_contact))


@pytest.mark.parametrize(
    ("field", "value"),
    [("controller", "telepathy"), ("gait", "gallop"), ("profile", "cheetah"), ("tick_s", 0.5)],
)
def test_unknown_choices_are_refused_naming_the_field(elma_specs, field, value):
    with pytest.raises(Invalid) as caught:
        Simulation(RunConfig(**{field: value}), elma_specs)
    assert caught.value.issues[0].loc == (field,)


@pytest.mark.parametrize(
    ("controller", "gait", "profile"),
    [
        ("afsm", "tripod", "elma"),
        ("afsm", "single", "genghis"),
        ("cpg-positioning", "pair", "elma"),
        ("cpg-sequencing", "tripod", "genghis"),
        ("cpg-heartbeat", "single", "elma"),
        ("learning", "tripod", "elma"),
    ],
)
def test_legs_at_rest_are_skipped_without_changing_anything(elma_specs, controller, gait, profile):
    def traced(skip: bool) -> Simulation:
        config = RunConfig(controller=controller, gait=gait, profile=profile, seed=3)
        sim = Simulation(config, elma_specs, skip_quiet=skip)
        sim.run_for(12)
        sim.bus.write("elma-leg-r3", "nviGroundOvr", 0)  # a lesion mid-run wakes a leg
        sim.run_for(12)
        return sim

    fast, slow = traced(True), traced(False)
    assert np.array_equal(metrics.angles(fast), metrics.angles(slow))
    assert np.array_equal(metrics.contacts(fast), metrics.contacts(slow))
    assert bytes(fast.bus.log_ticks) == bytes(slow.bus.log_ticks)
    assert bytes(fast.bus.log_variables) == bytes(slow.bus.log_variables)
    assert fast.bus.values == slow.bus.values


def test_alpha_balance_runs_every_40_ms(elma_specs, monkeypatch):
    from sim_bridge.sim.brain import Brain

    ran: list[int] = []
    balance = Brain._balance

    def spy(self: Brain) -> None:
        ran.append(self.clock.tick)
        balance(self)

    monkeypatch.setattr(Brain, "_balance", spy)
    run(elma_specs, 10, controller="afsm", gait="tripod")
    gaps = {b - a for a, b in itertools.pairwise(ran)}
    assert gaps == {4}  # ticks of 10 ms
    assert len(ran) == 250


def test_an_obstacle_inhibits_the_walk_machines_triggers_for_exactly_its_time(elma_specs):
    """The avoid layer: each obstacle report blocks the triggers for the time constant."""
    sim = run(elma_specs, 10, profile="genghis", controller="afsm", gait="tripod")
    sim.bus.write("elma-head", "nviObstacle", 1)
    reported = sim.clock.tick  # delivered at the end of this tick, seen at the next
    sim.run_for(10)
    triggers = {
        i for i, v in enumerate(sim.bus.variables) if v.node == "elma-head" and "Trigger" in v.name
    }
    sent = sorted(
        t for t, i in zip(sim.bus.log_ticks, sim.bus.log_variables, strict=True) if i in triggers
    )
    window = sim.clock.ticks(2.0)
    start = reported + 1
    assert not [t for t in sent if start <= t < start + window]
    assert [t for t in sent if start - 120 <= t < start]  # it was walking before
    after = [t for t in sent if t >= start + window]
    assert after
    assert after[0] < start + window + 120  # and walks on at the next trigger period
