"""The SQL spelling of reach (lists, features, tags) agrees with the one decision in lom.access."""

from __future__ import annotations

import itertools

from sqlalchemy import select

from lom.access import SYSTEM, Act, NodeRef, Principal, Scope, allows
from lom.node import NodeCreate
from storage import nodes, orm

PLACES = [
    ("bldg-a.1", "north"),
    ("bldg-a.2", None),
    ("bldg-b.1", "north"),
    ("bldg-b.2", "south"),
    ("bldg_a.1", None),
    ("c", "south"),
]
REACHES = [
    ((), ("north",)),
    (("bldg-a.",), ()),
    (("bldg-a.",), ("south",)),
    (("bldg_",), ()),  # LIKE's wildcard is literal in a prefix: not bldg-a.1
    (("bldg-",), ("nowhere",)),
]


def test_the_sql_filter_and_the_decision_reach_the_same_nodes(session):
    for node_id, site in PLACES:
        location = {"site": site} if site else {}
        nodes.create_node(
            session,
            NodeCreate.model_validate({"id": node_id, "name": node_id, "location": location}),
            actor=SYSTEM,
        )
    for prefixes, sites in REACHES:
        principal = Principal("t", "limited", frozenset({Scope.read}), prefixes, sites)
        by_sql = set(session.scalars(select(orm.Node.id).where(nodes.reaches((prefixes, sites)))))
        decided = {n for n, s in PLACES if allows(principal, Act.read, NodeRef(n, s))}
        assert by_sql == decided, (prefixes, sites)
        assert {n for n, _ in PLACES if nodes.reachable(session, principal, n)} == decided


def test_an_unlimited_caller_reaches_every_node_without_a_query(session, monkeypatch):
    unlimited = Principal("t", "all", frozenset({Scope.read}))
    ids = {f"n{i}" for i in itertools.islice(itertools.count(), 5)}
    monkeypatch.setattr(session, "execute", None)  # any query would fail
    assert all(nodes.reachable(session, unlimited, n) for n in ids)
