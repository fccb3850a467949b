"""Learnt leg paths: the critic's rules, the probabilities, roulette, visits, convergence."""

import random
import statistics

import numpy as np
import pytest
from scipy import stats

from sim_bridge.sim import bandwidth
from sim_bridge.sim.learning import (
    DIRECTIONS,
    PENALTY,
    PHASES,
    PROBABILITY_TOLERANCE,
    REWARD,
    SMALL_PENALTY,
    TILES,
    PathLearner,
    Workspace,
    critic,
    in_bounds,
    learn,
    settle_step,
)
from tests.sim_bridge.sim.conftest import run

FORWARD, UP = 1, 1


def expected(phase: str, column: int, dc: int, dr: int) -> float:
    """The chapter's rules, read directly: retraction wants rearwards or down, protraction up
    out of the rear column, down in the front one, forwards or up in between."""
    if phase == "retract":
        good = (dc == -FORWARD or dr == -UP) and dc != FORWARD and dr != UP
        return REWARD if good else -PENALTY
    if column == 0:
        if (dc, dr) == (0, UP):
            return REWARD
        return -SMALL_PENALTY if dc == FORWARD else -PENALTY
    if column == TILES - 1:
        return REWARD if (dc, dr) == (0, -UP) else -PENALTY
    good = (dc == FORWARD or dr == UP) and dc != -FORWARD and dr != -UP
    return REWARD if good else -PENALTY


def test_the_critic_follows_the_rules_for_every_tile_and_direction():
    checked = 0
    for phase in PHASES:
        for column in range(TILES):
            for row in range(TILES):
                for d, (dc, dr) in enumerate(DIRECTIONS):
                    if in_bounds(column, row, d):
                        assert critic(phase, column, d) == expected(phase, column, dc, dr)
                        checked += 1
    # 420 stored directions a phase: 512 less those that would leave the tiling
    assert checked == 2 * 420


def test_edge_and_corner_tiles_store_only_moves_that_stay_in_bounds():
    space = Workspace.fresh("protract")
    assert sum(p > 0 for p in space.probabilities[0][0]) == 3  # a corner
    assert sum(p > 0 for p in space.probabilities[3][0]) == 5  # an edge
    assert sum(p > 0 for p in space.probabilities[3][3]) == 8


def test_probabilities_stay_non_negative_and_sum_to_one_after_every_update():
    learner = PathLearner()
    rng = random.Random(4)
    for half in range(60):
        learner.begin(PHASES[half % 2])
        while not learner.arrived:
            learner.move(rng)
            space = learner.workspaces[learner.phase]
            tile = space.probabilities
            for column in range(TILES):
                for row in range(TILES):
                    weights = tile[column][row]
                    assert min(weights) >= 0.0
                    assert abs(sum(weights) - 1.0) <= PROBABILITY_TOLERANCE


def test_a_reward_and_a_penalty_move_the_chosen_probability_then_renormalise():
    space = Workspace.fresh("retract")
    before = space.probabilities[4][4][6]  # W, rewarded when retracting
    value, _ = space.reinforce(4, 4, 6)
    assert value == pytest.approx((before + REWARD) / (1 + REWARD))
    north = space.probabilities[4][4][0]
    value, _ = space.reinforce(4, 4, 0)  # N, penalised
    assert value == pytest.approx((north - PENALTY) / (1 - PENALTY))


def test_the_roulette_wheel_draws_in_proportion_to_the_probabilities():
    space = Workspace.fresh("protract")
    weights = [0.3, 0.05, 0.25, 0.1, 0.05, 0.1, 0.1, 0.05]
    space.probabilities[3][3] = list(weights)
    rng = random.Random(11)
    draws = [space.choose(3, 3, rng) for _ in range(10_000)]
    observed = np.bincount(draws, minlength=8)
    assert stats.chisquare(observed, np.array(weights) * len(draws)).pvalue > 0.01


def test_visit_counts_sum_to_the_moves_and_match_the_tiles_entered():
    learner = PathLearner()
    rng = random.Random(2)
    entered = {phase: np.zeros((TILES, TILES), int) for phase in PHASES}
    for half in range(20):
        learner.begin(PHASES[half % 2])
        while not learner.arrived:
            learner.move(rng)
            entered[learner.phase][learner.column, learner.row] += 1
    for phase in PHASES:
        assert np.array_equal(np.array(learner.workspaces[phase].visits), entered[phase])
    assert sum(int(v.sum()) for v in entered.values()) == learner.updates


def test_over_twenty_seeds_the_step_times_settle():
    """The chapter: spread 0.96 at step 4 and 0.097 at step 50; settled after about 50."""
    hz = 18.0  # the brain's step-interval pattern generator
    runs = np.array([learn(random.Random(seed), 70) for seed in range(20)]) / hz
    spread = runs.std(axis=0)
    assert spread[3] / spread[49] >= 5
    settled = [settle_step(list(r)) or len(r) + 1 for r in runs]
    assert statistics.median(settled) <= 60


def test_in_the_robot_learning_shortens_the_steps_and_costs_more_bandwidth(elma_specs):
    sim = run(elma_specs, 240, controller="learning", gait="tripod", seed=5)
    steps = sim.step_times()
    assert len(steps) > 30
    assert statistics.mean(steps[-10:]) < statistics.mean(steps[:5]) / 3
    afsm = run(elma_specs, 80, controller="afsm", gait="tripod")
    learnt = bandwidth.report(sim.bus, 1.0, since_s=20).total.utilisation_pct
    assert learnt > 1.5 * bandwidth.report(afsm.bus, 1.0, since_s=20).total.utilisation_pct


def test_the_indexed_learning_value_is_the_update_just_made(elma_specs):
    sim = run(elma_specs, 3, controller="learning", gait="tripod", seed=1)
    leg = sim.legs[0]
    assert leg.learnt is not None
    assert leg.learner is not None
    index, value = leg.learnt
    phase, rest = divmod(index, 576)
    tile, slot = divmod(rest, 9)
    column, row = divmod(tile, TILES)
    space = leg.learner.workspaces[PHASES[phase]]
    assert space.probabilities[column][row][slot] == value


def test_learning_walks_a_tripod(elma_specs):
    from lom.errors import Invalid
    from sim_bridge.sim.run import RunConfig, Simulation

    with pytest.raises(Invalid) as caught:
        Simulation(RunConfig(controller="learning", gait="single"), elma_specs)
    assert caught.value.issues[0].loc == ("gait",)
