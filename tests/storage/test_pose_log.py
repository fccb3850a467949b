"""The pose log: samples in time order, and an interval too full refused, never cut short."""

import pytest

from lom.access import SYSTEM
from lom.errors import LimitExceeded, NotFound
from lom.node import Location, NodeCreate
from lom.poses import PoseSample
from storage import nodes, pose_log


@pytest.fixture
def robot(session):
    for leg in ("a", "b"):
        nodes.create_node(
            session,
            NodeCreate(id=f"leg-{leg}", name=leg, location=Location(site="bot")),
            actor=SYSTEM,
        )
    return "bot"


def samples(*times: float, node: str = "leg-a") -> list[PoseSample]:
    return [PoseSample(t=t, node=node, joints={"alpha": t}) for t in times]


def test_samples_come_back_in_time_order_within_the_interval(session, robot):
    pose_log.record(session, robot, samples(3.0, 1.0, 2.0) + samples(2.0, node="leg-b"))

    found = pose_log.read(session, robot, 1.5, 3.0)

    assert [(s.t, s.node) for s in found] == [(2.0, "leg-a"), (2.0, "leg-b"), (3.0, "leg-a")]


def test_a_sample_of_another_robot_is_refused_and_nothing_is_recorded(session, robot):
    nodes.create_node(
        session, NodeCreate(id="other", name="o", location=Location(site="elsewhere")), actor=SYSTEM
    )

    with pytest.raises(NotFound) as caught:
        pose_log.record(session, robot, samples(1.0) + samples(2.0, node="other"))

    assert caught.value.issues[0].loc == ("samples", 1, "node")
    assert pose_log.read(session, robot) == []


def test_an_interval_over_the_limit_is_refused_with_the_largest_to_that_fits(session, robot):
    pose_log.record(session, robot, samples(1.0, 2.0, 3.0, 4.0))

    with pytest.raises(LimitExceeded) as caught:
        pose_log.read(session, robot, limit=3)

    assert caught.value.issues[0].loc == ("to",)
    assert caught.value.extra == {"limit": 3, "fits_to": 3.0}
    assert len(pose_log.read(session, robot, stop=caught.value.extra["fits_to"], limit=3)) == 3


def test_samples_sharing_the_cut_time_are_kept_out_of_the_suggested_interval(session, robot):
    pose_log.record(session, robot, samples(1.0, 2.0) + samples(2.0, node="leg-b"))

    with pytest.raises(LimitExceeded) as caught:
        pose_log.read(session, robot, limit=2)

    assert caught.value.extra["fits_to"] == 1.0
    assert len(pose_log.read(session, robot, stop=1.0, limit=2)) == 1
