"""Import of whole bundles: an upsert writes, batch by batch, what one save per node writes."""

from __future__ import annotations

import copy
from datetime import UTC, datetime
from typing import Any

import pytest
from sqlalchemy import select

from lom.access import SYSTEM
from lom.errors import Duplicate, InUse, UnresolvedReference
from lom.node import NodeCreate
from storage import bundle, events, nodes, orm

NOW = datetime(2026, 12, 17, 12, 0, tzinfo=UTC)

UNCOMPARED = {"rate_buckets", "adjacency_revision", "adjacency_changes"}
"""Tables whose rows count writes rather than hold what was written: a bulk write bumps the
route graph once a batch, a save once a node."""


def node(
    node_id: str,
    *,
    name: str | None = None,
    temp: float = 20.0,
    lamp_type: str = "SNVT_switch",
    feeds: list[tuple[str, str]] | None = None,
    edges: list[str] | None = None,
    guid: str | None = None,
    tag: tuple[str, str | None] | None = None,
    neuron: str | None = None,
    site: str | None = None,
) -> dict[str, Any]:
    lom: dict[str, Any] = {
        "control": {
            "blocks": [
                {
                    "name": "room",
                    "network_variables": [
                        {"name": "nviLamp", "direction": "in", "type": lamp_type},
                        {
                            "name": "nvoLamp",
                            "direction": "out",
                            "type": "SNVT_switch",
                            "connections": [{"node": n, "nv": v} for n, v in feeds or []],
                        },
                        {
                            "name": "nvoTemp",
                            "direction": "out",
                            "type": "SNVT_temp_p",
                            "value": temp,
                        },
                    ],
                }
            ]
        },
        "adjacency": {
            "edges": [{"to": to, "difficulty": 1.0, "kind": "corridor"} for to in edges or []]
        },
    }
    if guid is not None:
        lom["static_features"] = {"features": [{"guid": guid, "kind": "telephone", "label": "T"}]}
    if tag is not None:
        lom["dynamic_features"] = {"tags": [{"tag": tag[0], "kind": "person", "reader": tag[1]}]}
    out: dict[str, Any] = {"id": node_id, "name": name or node_id.upper(), "lom": lom}
    if neuron is not None:
        out["neuron_id"] = neuron
    if site is not None:
        out["location"] = {"site": site}
    return out


FIRST = [
    node("a", edges=["b"], neuron="000000000001"),
    node("b", tag=("t-1", "gate"), guid="urn:g:1"),
    node("c", guid="urn:g:2", site="north"),
    node("d", tag=("t-2", None), neuron="000000000002"),
    node("e", edges=["a", "b"]),
    node("x", feeds=[("a", "nviLamp")]),  # outside the second bundle, feeding a's input
]

SECOND = [
    node("a", name="Hall", temp=21.5, edges=["b"], neuron="000000000001"),  # a value, a name
    node("b", tag=("t-1", "door"), guid="urn:g:1", feeds=[("a", "nviLamp")]),  # a new reader
    node("c", guid="urn:g:3", site="south", edges=["d"]),  # a feature, a site, an edge
    node("d", tag=("t-2", None), neuron="000000000002"),  # as it stands
    node("e", edges=["b"]),  # an edge fewer
]


def parsed(documents: list[dict[str, Any]]) -> list[NodeCreate]:
    return [NodeCreate.model_validate(copy.deepcopy(d)) for d in documents]


@pytest.fixture
def frozen(monkeypatch: pytest.MonkeyPatch) -> datetime:
    """One clock for both ways of writing, so that what they stamp can be compared."""
    for module in (nodes.write, bundle):
        monkeypatch.setattr(module, "utcnow", lambda: NOW)
    return NOW


def stored(session: Any) -> dict[str, list[tuple[Any, ...]]]:
    """Every row of every compared table, primary keys replaced by the node they belong to."""
    ids = {pk: i for pk, i in session.execute(select(orm.Node.pk, orm.Node.id))}
    out = {}
    for table in orm.Base.metadata.sorted_tables:
        if table.name in UNCOMPARED:
            continue
        found = []
        for row in session.execute(table.select()).mappings():
            found.append(
                tuple(
                    (name, ids.get(value, value) if name.endswith("_pk") else value)
                    for name, value in row.items()
                    if name not in ("pk", "seq")
                )
            )
        out[table.name] = sorted(found, key=repr)
    return out


def written(database: Any, write: Any) -> tuple[dict[str, Any], list[Any]]:
    """What ``write(session)`` leaves in the store after FIRST, and the events it announces."""
    with database.write() as session:
        undone = session.begin_nested()
        bundle.import_bundle(session, [], parsed(FIRST))
        session.info.pop(events.PENDING, None)
        write(session)
        result = stored(session), list(session.info.pop(events.PENDING, []))
        undone.rollback()
    return result


def test_an_upsert_writes_what_one_save_a_node_writes(database, frozen):
    def saved_one_by_one(session: Any) -> None:
        for data in parsed(SECOND):
            nodes.save(session, nodes.lock(session, data.id), data, actor=SYSTEM)

    def upserted(session: Any) -> None:
        report = bundle.import_bundle(session, [], parsed(SECOND), mode="upsert", batch=2)
        assert (report.nodes_created, report.nodes_replaced, report.edges) == (0, 5, 3)

    by_save, told_by_save = written(database, saved_one_by_one)
    by_import, told_by_import = written(database, upserted)
    assert by_import == by_save
    assert told_by_import == told_by_save
    history = [dict(r) for r in by_import["node_history"] if dict(r)["revision"] == 2]
    assert {h["node_pk"]: h["model"] for h in history} == {
        "a": "node",
        "b": "node",
        "c": "node",
        "d": "dynamic_features",  # last_seen, left out, is cleared
        "e": "adjacency",
    }
    sightings = [dict(r) for r in by_import["tag_sightings"]]
    assert {(s["tag"], s["reader"]) for s in sightings} == {
        ("t-1", "gate"),
        ("t-1", "door"),
        ("t-2", None),
    }


def test_values_move_between_nodes_of_one_batch(database, frozen):
    """What one save a node refuses (each would take what the other still holds), a batch
    allows: the bundle's end state is what is checked."""
    swapped = [
        node("b", tag=("t-2", None), guid="urn:g:2"),
        node("c", guid="urn:g:1", site="north"),
        node("d", tag=("t-1", "gate"), neuron="000000000001"),
        node("a", edges=["b"], neuron="000000000002"),
    ]
    with database.write() as session:
        bundle.import_bundle(session, [], parsed(FIRST))
        refused = session.begin_nested()
        b = nodes.lock(session, "b")
        with pytest.raises(Duplicate):
            nodes.save(session, b, parsed(swapped)[0], actor=SYSTEM)
        refused.rollback()
        report = bundle.import_bundle(session, [], parsed(swapped), mode="upsert")
        assert report.nodes_replaced == 4
        documents = {i: nodes.find(session, i).doc() for i in ("a", "b", "c", "d")}
    assert documents["b"]["lom"]["dynamic_features"]["tags"][0]["tag"] == "t-2"
    assert documents["d"]["lom"]["dynamic_features"]["tags"][0]["tag"] == "t-1"
    assert documents["b"]["lom"]["static_features"]["features"][0]["guid"] == "urn:g:2"
    assert documents["c"]["lom"]["static_features"]["features"][0]["guid"] == "urn:g:1"
    assert (documents["a"]["neuron_id"], documents["d"]["neuron_id"]) == (
        "000000000002",
        "000000000001",
    )
    assert {d["revision"] for d in documents.values()} == {2}  # none rewritten twice


def test_a_connection_or_edge_may_lead_to_a_node_of_a_later_batch(database):
    later = [
        node("p", feeds=[("s", "nviLamp")], edges=["s"]),
        node("q"),
        node("r"),
        node("s"),
    ]
    with database.write() as session:
        bundle.import_bundle(session, [], parsed(later), batch=2)
        assert nodes.referring_nodes(session, "s") == {"p"}
        bundle.import_bundle(session, [], parsed(later), mode="upsert", batch=1)
        assert nodes.referring_nodes(session, "s") == {"p"}


def test_a_variable_fed_from_outside_the_bundle_keeps_its_type(database, snapshot):
    with database.write() as session:
        bundle.import_bundle(session, [], parsed(FIRST))
    before = snapshot()
    retyped = [node("e", edges=["a", "b"]), node("a", lamp_type="SNVT_temp_p", edges=["b"])]
    with pytest.raises(InUse) as refused, database.write() as session:
        bundle.import_bundle(session, [], parsed(retyped), mode="upsert")
    assert refused.value.issues[0].loc == ("nodes", 1, "lom", "control")
    assert "'x' is connected to a/nviLamp" in refused.value.message
    assert snapshot() == before


def test_a_connection_of_the_bundle_that_no_longer_fits_names_its_place(database, snapshot):
    with database.write() as session:
        bundle.import_bundle(session, [], parsed(FIRST))
    before = snapshot()
    retyped = [node("x", feeds=[("a", "nviLamp")]), node("a", lamp_type="SNVT_temp_p")]
    with pytest.raises(UnresolvedReference) as refused, database.write() as session:
        bundle.import_bundle(session, [], parsed(retyped), mode="upsert")
    issue = refused.value.issues[0]
    assert issue.loc[:2] == ("nodes", 0)
    assert issue.loc[-1] == "nv"
    assert "a/nviLamp is SNVT_temp_p, not SNVT_switch" in issue.message
    assert snapshot() == before


def test_a_value_held_outside_the_bundle_is_refused_on_upsert(database, snapshot):
    with database.write() as session:
        bundle.import_bundle(session, [], parsed(FIRST))
    before = snapshot()
    taking = [node("e", guid="urn:g:2"), node("a", neuron="000000000002")]
    with pytest.raises(Duplicate) as refused, database.write() as session:
        bundle.import_bundle(session, [], parsed(taking), mode="upsert")
    assert [(i.loc, i.message) for i in refused.value.issues] == [
        (("nodes", 1, "neuron_id"), "neuron '000000000002' belongs to 'd'"),
        (
            ("nodes", 0, "lom", "static_features", "features", 0, "guid"),
            "guid 'urn:g:2' belongs to 'c'",
        ),
    ]
    assert snapshot() == before
