"""The write pipeline, step by step, at the storage level: what save checks, stamps and writes."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

import orjson
import pytest
from sqlalchemy import select

from lom.access import SYSTEM
from lom.errors import Duplicate, UnresolvedReference
from lom.node import NodeCreate
from storage import events, nodes, orm
from storage.nodes import rows
from tests.factories import block, feature, node, nv

THEN = datetime(2026, 1, 1, tzinfo=UTC)


def made(session: Any, **fields: Any) -> nodes.Stored:
    data = NodeCreate.model_validate(node(**fields))
    nodes.create_node(session, data, actor=SYSTEM)
    return nodes.lock(session, data.id)


def edited(stored: nodes.Stored, edit: Any) -> NodeCreate:
    content = nodes.editable(stored.doc())
    edit(content)
    return NodeCreate.model_validate(content)


def lamp(value: float) -> dict[str, Any]:
    return nv("nvoLevel", "out", "SNVT_lev_percent", value=value)


def test_a_changed_value_is_stamped_and_nothing_else(session):
    stored = made(session, blocks=[block("room", lamp(10.0), nv("nviLamp"))])
    variables = stored.doc()["lom"]["control"]["blocks"][0]["network_variables"]
    assert [v["updated_at"] for v in variables] == [None, None]

    def raise_level(content: dict[str, Any]) -> None:
        content["lom"]["control"]["blocks"][0]["network_variables"][0]["value"] = 55.0

    data = edited(stored, raise_level)
    public = nodes.save(session, stored, data, actor=SYSTEM)
    level, switch = public.lom.control.variables()
    assert level.updated_at is not None
    assert switch.updated_at is None
    assert data.lom.control.variables()[0].updated_at is None  # what was handed in is as it was


def test_stamping_copies_nothing_when_nothing_is_due(session):
    stored = made(session, blocks=[block("room", lamp(10.0))], tags=[tag_of("t-1")])
    data = NodeCreate.model_validate(nodes.editable(stored.doc()))
    stamped, sighted = nodes.stamp(stored.doc(), data, THEN)
    assert stamped is data
    assert sighted == []


def tag_of(name: str, **extra: Any) -> dict[str, Any]:
    return {"tag": name, "kind": "person", **extra}


def test_a_reader_change_is_a_sighting_now(session):
    stored = made(session, tags=[tag_of("t-2", reader="gate")])

    def moved(content: dict[str, Any]) -> None:
        content["lom"]["dynamic_features"]["tags"][0]["reader"] = "door"

    stamped, sighted = nodes.stamp(stored.doc(), edited(stored, moved), THEN)
    assert [(t.tag, t.reader, t.last_seen) for t in sighted] == [("t-2", "door", THEN)]
    assert stamped.lom.dynamic_features.tags[0].last_seen == THEN


def test_a_rule_broken_anywhere_writes_nothing(session, snapshot):
    made(session, features=[feature("urn:taken")])
    stored = made(session, edges=[])
    before = snapshot()
    for edit, kind in (
        (
            lambda c: c["lom"].update(static_features={"features": [feature("urn:taken")]}),
            Duplicate,
        ),
        (
            lambda c: c["lom"].update(adjacency={"edges": [{"to": "nobody", "difficulty": 1}]}),
            UnresolvedReference,
        ),
    ):
        savepoint = session.begin_nested()
        with pytest.raises(kind):
            nodes.save(session, stored, edited(stored, edit), actor=SYSTEM)
        savepoint.rollback()
        assert snapshot() == before


def test_a_save_writes_its_history_row_and_announces_itself(session):
    stored = made(session, edges=[])
    session.info.pop(events.PENDING, None)
    data = edited(stored, lambda c: c.update(name="Renamed"))
    public = nodes.save(session, stored, data, actor=SYSTEM)
    history = session.scalars(
        select(orm.HistoryEntry).where(orm.HistoryEntry.node_pk == stored.pk)
    ).all()
    assert [(h.revision, h.model, h.change) for h in history][-1] == (
        2,
        "node",
        {"name": "Renamed"},
    )
    ((topic, kind, told),) = session.info[events.PENDING]
    assert (topic, kind) == (events.node_topic(public.id), "lom")
    assert told == {
        "node": public.id,
        "revision": 2,
        "etag": nodes.etag(2, public.created_at),
        "model": "node",
        "created": False,
    }


def test_changes_of_a_lom_written_again_as_it_stands_are_none(session):
    stored = made(session, blocks=[block("room", lamp(10.0))], edges=[])
    document = stored.document.replace(b'"name":"A node"', b'"name":"B"')
    assert nodes.changes(stored, document) == (set(), {"name": "B"})
    lom = orjson.loads(document)
    lom["lom"]["control"]["blocks"][0]["network_variables"][0]["value"] = 20.0
    changed, change = nodes.changes(stored, orjson.dumps(lom))
    assert changed == {"control"}
    assert set(change) == {"name", "lom"}


def test_a_node_naming_its_type_again_keeps_its_pinned_version():
    old = {"device_type": "servo", "device_type_version": "1.0.0"}
    again = NodeCreate.model_validate({"id": "a", "name": "A", "device_type": "servo"})
    assert nodes.kept_version(old, again).device_type_version == "1.0.0"
    other = NodeCreate.model_validate({"id": "a", "name": "A", "device_type": "valve"})
    assert nodes.kept_version(old, other).device_type_version is None
    assert nodes.kept_version(None, again) is again


def test_the_rows_a_save_writes_are_the_rows_of_its_document(session):
    stored = made(
        session,
        blocks=[block("room", lamp(10.0), nv("nviLamp"))],
        features=[feature("urn:f-1")],
        tags=[tag_of("t-3")],
        edges=[],
    )
    row = session.get(orm.Node, stored.pk)
    assert row is not None
    assert rows.document_from_rows(session, row)["lom"] == orjson.loads(stored.document)["lom"]
