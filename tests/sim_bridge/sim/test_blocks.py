"""The performance model's blocks: servo slew, ground contact, suppression and inhibition."""

import math

import pytest

from models3d import elma_body
from sim_bridge.sim.blocks import CONTACT_TOLERANCE_M, GroundContact, Inhibitor, Servo, Suppressor

DT = 0.01


@pytest.mark.parametrize(("start", "target", "slew"), [(0, 30, 60), (10, -25, 60), (0, 7, 300)])
def test_a_servo_reaches_its_target_after_delta_over_slew_without_overshoot(start, target, slew):
    servo = Servo(slew, DT, 40.0, position=start)
    servo.command(target)
    trace = [servo.step() for _ in range(400)]

    arrived = next(k for k, p in enumerate(trace, 1) if p == target)
    assert abs(arrived * DT - abs(target - start) / slew) <= DT
    lo, hi = sorted((start, target))
    assert all(lo <= p <= hi for p in trace)  # never past the target
    steps = [abs(b - a) for a, b in zip([start, *trace], trace, strict=False)]
    assert max(steps) <= slew * DT + 1e-12


def test_a_servo_command_is_held_to_its_limit():
    servo = Servo(60, DT, 35.0)
    servo.command(90)
    assert servo.target == 35.0


def test_ground_contact_is_the_foot_within_tolerance_of_the_ground():
    sensor = GroundContact("l1", 0.0)
    ground = elma_body.foot_position("l1", 0, 0)[2]
    lift = elma_body.foot_position("l1", 0, sensor.threshold_deg)[2] - ground
    assert lift == pytest.approx(CONTACT_TOLERANCE_M, abs=1e-9)
    assert sensor.contact(20.0, 0.0)
    assert sensor.contact(-20.0, sensor.threshold_deg)
    assert not sensor.contact(0.0, sensor.threshold_deg + 0.01)


def test_the_override_input_wins_over_the_model():
    sensor = GroundContact("r2", 0.0)
    assert not sensor.contact(0.0, 0.0, override=0)  # a lesion: the foot seems up
    assert sensor.contact(0.0, 20.0, override=1)
    assert sensor.contact(0.0, 0.0, override=-1)


def test_suppression_replaces_the_input_for_exactly_its_period():
    period = 25
    suppressor = Suppressor(period)
    replaced = []
    for tick in range(90, 140):  # a scripted timeline: the side tap fires at tick 100
        if tick == 100:
            suppressor.side(9.0, tick)
        if suppressor(1.0, tick) == 9.0:
            replaced.append(tick)
    assert replaced == list(range(100, 100 + period))


def test_inhibition_blocks_the_output_for_exactly_its_period():
    period = 7
    inhibitor = Inhibitor(period)
    blocked = []
    for tick in range(30):
        if tick == 10:
            inhibitor.inhibit(tick)
        if not inhibitor.passes(tick):
            blocked.append(tick)
    assert blocked == list(range(10, 10 + period))


def test_a_new_side_signal_restarts_the_suppression():
    suppressor = Suppressor(10)
    suppressor.side(1.0, 0)
    suppressor.side(2.0, 5)
    assert suppressor(0.0, 14) == 2.0
    assert suppressor(0.0, 15) == 0.0
    assert math.isclose(suppressor.value, 2.0)
