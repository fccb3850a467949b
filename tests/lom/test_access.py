"""The one decision: who may act on what, by kind of target."""

from __future__ import annotations

import pytest

from lom.access import (
    IMPLIED,
    SYSTEM,
    Act,
    NodeRef,
    OwnedRef,
    Principal,
    RobotRef,
    Scope,
    Spanning,
    allows,
    expand,
    may_place,
)
from lom.errors import Forbidden, NotFound

ADMIN = expand(frozenset({Scope.admin}))
EVERYONE = Principal("t-all", "unlimited", ADMIN)
TENANT_A = Principal("t-a", "tenant a", ADMIN, node_prefixes=("bldg-a.",))
NORTH = Principal("t-n", "north", ADMIN, sites=("north",))
NOBODY = Principal.anonymous(may_read=True)


def test_every_scope_is_implied_by_admin_and_registry_implies_read():
    assert set(IMPLIED) == set(Scope)
    assert expand(frozenset({Scope.admin})) == frozenset(Scope)
    assert expand(frozenset({Scope.registry})) == {Scope.registry, Scope.read}


@pytest.mark.parametrize(
    ("principal", "target", "expected"),
    [
        (EVERYONE, NodeRef("anything", None), True),
        (TENANT_A, NodeRef("bldg-a.1", None), True),
        (TENANT_A, NodeRef("bldg-b.1", "north"), False),
        (NORTH, NodeRef("bldg-b.1", "north"), True),
        (NORTH, NodeRef("bldg-b.1", None), False),
        (NORTH, NodeRef("bldg-b.1", "south"), False),
        (NORTH, RobotRef("north"), True),
        (NORTH, RobotRef("elma"), False),
        (TENANT_A, RobotRef("elma"), False),
        (EVERYONE, RobotRef("elma"), True),
    ],
)
def test_nodes_and_robots_are_reached_by_prefix_or_site(principal, target, expected):
    assert allows(principal, Act.write, target) is expected
    assert allows(principal, Act.read, target) is expected


def test_owned_things_are_their_openers_alone_whatever_the_scopes():
    mine = OwnedRef(TENANT_A.key)
    assert allows(TENANT_A, Act.write, mine)
    assert not allows(EVERYONE, Act.read, mine)  # not even an unlimited admin
    assert not allows(SYSTEM, Act.read, mine)
    anonymous = OwnedRef(NOBODY.key)
    assert allows(NOBODY, Act.write, anonymous)
    assert not allows(TENANT_A, Act.write, anonymous)
    missing = NotFound("no session 'x'")
    with pytest.raises(NotFound) as raised:
        EVERYONE.require_owner(TENANT_A.key, missing)
    assert raised.value is missing  # the very answer a missing one gets


@pytest.mark.parametrize("spanning", list(Spanning))
def test_what_spans_every_node_is_written_only_by_an_unlimited_caller(spanning):
    assert allows(EVERYONE, Act.write, spanning)
    assert allows(SYSTEM, Act.write, spanning)
    assert not allows(TENANT_A, Act.write, spanning)
    assert not allows(NORTH, Act.write, spanning)
    assert allows(TENANT_A, Act.read, spanning) is (spanning is Spanning.registry)
    with pytest.raises(Forbidden):
        NORTH.require_unlimited("it", spanning)


def test_a_node_is_placed_only_where_no_other_tenant_would_see_it_unasked():
    claimed = (("bldg-a.", "bldg-c."), ("north", "south"))

    def placed(who: Principal, node_id: str, site: str | None, **how: bool) -> bool:
        return may_place(
            who, NodeRef(node_id, site), claimed, **{"moving": False, "site_held": False, **how}
        )

    assert placed(EVERYONE, "bldg-c.1", "south", site_held=True)
    assert placed(TENANT_A, "bldg-a.1", None)
    assert placed(TENANT_A, "bldg-a.1", "lab")  # a site nobody holds
    assert not placed(TENANT_A, "bldg-a.1", "elma", site_held=True)  # a robot's nodes are there
    assert not placed(TENANT_A, "bldg-a.1", "north")  # north's token
    assert not placed(TENANT_A, "bldg-b.1", None)  # out of reach
    assert placed(NORTH, "n-1", "north", site_held=True)  # its own site, whoever is in it
    assert not placed(NORTH, "bldg-a.9", "north")  # a new id in tenant a's prefix
    assert placed(NORTH, "bldg-a.9", "north", moving=True)  # moving: the id is not new
    assert not placed(NORTH, "n-1", None)  # out of its site: unreached


def test_every_kind_of_target_has_a_rule():
    with pytest.raises(TypeError):
        allows(TENANT_A, Act.read, "a node id is not a target")  # type: ignore[arg-type]
    assert SYSTEM.key == "server"  # what the server opens is no caller's, anonymous or not
