"""The one path of values: current value, series, delivery, no model edit; and documents that
show the current values whether or not they were rendered again."""

from datetime import timedelta

import orjson
import pytest
from sqlalchemy import func, select

from lom.access import SYSTEM, Principal, Scope
from lom.errors import Forbidden, Invalid, NotFound, ReadOnly
from lom.node import NodeCreate
from sim_bridge.seed import seed
from storage import nodes, orm, values
from storage.nodes import rows
from storage.types import utcnow
from storage.values import BOTH, Value, from_micros, micros

LEG = "elma-leg-l1"
SOON = timedelta(seconds=60)


@pytest.fixture
def seeded(session, app):
    seed(session, app.state.services.blobs)


def ingest(session, items, *, actor=SYSTEM, may_set=BOTH, now=None, **options):
    return values.ingest(
        session,
        items,
        actor=actor,
        may_set=may_set,
        source=options.pop("source", "rest"),
        now=now or utcnow(),
        max_future=SOON,
        **options,
    )


def points(session, node_id, name):
    """``(t_us, value, source)`` of one series, in time order."""
    return session.execute(
        select(orm.SeriesPoint.t_us, orm.SeriesPoint.value, orm.SeriesPoint.source)
        .join(orm.Series, orm.Series.pk == orm.SeriesPoint.series)
        .join(orm.Node, orm.Node.pk == orm.Series.node_pk)
        .where(orm.Node.id == node_id, orm.Series.name == name)
        .order_by(orm.SeriesPoint.t_us)
    ).all()


def windows(session, value):
    """The rollup windows of one series, without its number."""
    r = orm.SeriesRollup
    return session.execute(
        select(r.width_us, r.t_us, r.n, r.total, r.first, r.last)
        .join(orm.Series, orm.Series.pk == r.series)
        .join(orm.Node, orm.Node.pk == orm.Series.node_pk)
        .where(orm.Node.id == value.node, orm.Series.name == value.nv)
        .order_by(r.width_us, r.t_us)
    ).all()


def variables_of(document):
    doc = orjson.loads(document.body)
    return {
        nv["name"]: nv
        for block in rows.blocks_of(doc["lom"]["control"])
        for nv in block["network_variables"]
    }


def test_a_value_lands_in_its_row_its_series_and_the_read_document_not_the_history(session, seeded):
    before = nodes.document(session, LEG)
    history = session.scalar(select(func.count()).select_from(orm.HistoryEntry))
    at = utcnow()

    done = ingest(session, [Value(LEG, "nvoAlphaPos", 12.345)], now=at)

    assert [a.value for a in done.applied] == [12.34]  # SNVT_angle_deg's 0.02 degree steps
    after = nodes.document(session, LEG)
    assert after.etag == done.etags[LEG] != before.etag
    assert variables_of(after)["nvoAlphaPos"]["value"] == 12.34
    assert orjson.loads(after.body)["revision"] == orjson.loads(before.body)["revision"] + 1
    assert after.lom == after.body[after.lom_offset : -1]
    assert points(session, LEG, "nvoAlphaPos") == [(micros(at), 12.34, "rest")]
    assert session.scalar(select(func.count()).select_from(orm.HistoryEntry)) == history
    row = session.get(orm.NodeVersion, nodes.pk_of(session, LEG))
    assert row.rendered_revision == row.revision - 1  # the cached document is behind


def test_a_refresh_stores_the_very_bytes_a_read_laid_over(session, seeded):
    ingest(session, [Value(LEG, "nvoAlphaPos", 3.0), Value("elma-head", "nviAlphaPosL1", 3.0)])
    shown = {d.id: d for d in nodes.documents(session, [LEG, "elma-head"])}

    assert values.refresh(session, 100) == 2
    assert values.refresh(session, 100) == 0
    stored = {d.id: d for d in nodes.documents(session, [LEG, "elma-head"])}
    assert stored == shown  # one ETag, one body
    row = session.get(orm.Node, nodes.pk_of(session, LEG))
    session.refresh(row)
    session.refresh(row.version)
    assert row.version.rendered_revision == row.version.revision
    assert orjson.loads(row.document) == rows.document_from_rows(session, row)


def test_a_model_edit_keeps_the_current_values(session, seeded):
    ingest(session, [Value(LEG, "nvoAlphaPos", 7.0)])
    stored = nodes.lock(session, LEG)
    content = nodes.editable(stored.doc())
    content["name"] = "Leg L1, renamed"
    nodes.save(session, stored, NodeCreate.model_validate(content), actor=SYSTEM, label="node")

    row = session.get(orm.NodeVersion, stored.pk)
    session.refresh(row)
    assert row.rendered_revision == row.revision
    assert variables_of(nodes.document(session, LEG))["nvoAlphaPos"]["value"] == 7.0


def test_values_of_one_variable_keep_their_order_and_the_latest_is_current(session, seeded):
    now = utcnow()
    done = ingest(
        session,
        [Value(LEG, "nvoAlphaPos", 1.0), Value(LEG, "nvoAlphaPos", 2.0)],
        now=now,
    )
    assert [micros(a.t) for a in done.applied] == [micros(now), micros(now) + 1]
    late = now - timedelta(seconds=5)
    ingest(session, [Value(LEG, "nvoAlphaPos", 9.0, late)])

    assert [p.value for p in points(session, LEG, "nvoAlphaPos")] == [9.0, 1.0, 2.0]
    # the late one joined the series; the current value is still the newest
    assert variables_of(nodes.document(session, LEG))["nvoAlphaPos"]["value"] == 2.0
    # one sent again at a time its series holds replaces it
    ingest(session, [Value(LEG, "nvoAlphaPos", 4.0, late)])
    assert [p.value for p in points(session, LEG, "nvoAlphaPos")] == [4.0, 1.0, 2.0]


def test_a_batch_with_bad_items_stores_exactly_the_good_ones(session, seeded, snapshot):
    now = utcnow()
    good = [Value(LEG, "nvoAlphaPos", 5.0), Value("elma-head", "nviAlphaPosL1", 6.0)]
    bad = [
        Value("nobody", "nvoAlphaPos", 1.0),
        Value(LEG, "nvoNothing", 1.0),
        Value(LEG, "nvoAlphaPos", 999.0),
        Value(LEG, "nvoAlphaPos", None),
        Value(LEG, "nvoAlphaPos", 1.0, now + SOON + timedelta(seconds=1)),
    ]

    def stored():  # a series' number is not rolled back on PostgreSQL: compare by name
        taken = snapshot()
        del taken["series"], taken["series_points"], taken["series_rollups"]
        return taken, [(points(session, v.node, v.nv), windows(session, v)) for v in good]

    trial = session.begin_nested()
    ingest(session, good, now=now)
    expected = stored()
    trial.rollback()

    done = ingest(session, [bad[0], good[0], *bad[1:3], good[1], *bad[3:]], now=now)

    assert [a.index for a in done.applied] == [1, 4]
    assert [(i, type(e), e.issues[0].loc) for i, e in done.refused] == [
        (0, NotFound, (0, "node")),
        (2, NotFound, (2, "nv")),
        (3, Invalid, (3, "value")),
        (5, Invalid, (5, "value")),
        (6, Invalid, (6, "t")),
    ]
    assert stored() == expected


def test_directions_follow_what_the_caller_may_set(session, seeded, snapshot):
    before = snapshot()
    done = ingest(
        session,
        [Value(LEG, "nvoAlphaPos", 1.0), Value(LEG, "nviGroundOvr", {"value": 0, "state": 0})],
        may_set=frozenset({"in"}),
    )
    assert [(i, type(e)) for i, e in done.refused] == [(0, ReadOnly)]
    done = ingest(
        session,
        [Value(LEG, "nviGroundOvr", {"value": 0, "state": 0})],
        may_set=frozenset({"out"}),
    )
    assert [(i, type(e)) for i, e in done.refused] == [(0, Forbidden)]
    assert snapshot() != before  # the input set with "in" was applied, alone


def test_an_output_is_delivered_along_its_connections(session, seeded):
    link = session.execute(
        select(orm.Connection.source_nv, orm.Connection.target_node, orm.Connection.target_nv)
        .join(orm.Node, orm.Node.pk == orm.Connection.node_pk)
        .where(orm.Node.id == LEG)
        .order_by(orm.Connection.position)
    ).first()
    assert link is not None, "the seeded leg reports to the head"
    name, target, target_nv = link
    done = ingest(session, [Value(LEG, name, 4.0)])
    assert (target, target_nv) in done.applied[0].delivered_to
    assert points(session, target, target_nv)[-1][1] == 4.0
    assert variables_of(nodes.document(session, target))[target_nv]["value"] == 4.0
    # a simulated channel delivers by itself
    done = ingest(session, [Value(LEG, name, 6.0)], deliver=False)
    assert done.applied[0].delivered_to == ()
    assert points(session, target, target_nv)[-1][1] == 4.0


def test_a_delivery_reaches_a_variable_the_batch_does_not_name_of_a_node_it_does(session, seeded):
    """The batch's variables are read by name; a connection's target among the batch's
    nodes, but not among its variables, is read when the value is delivered."""
    name, target, target_nv = session.execute(
        select(orm.Connection.source_nv, orm.Connection.target_node, orm.Connection.target_nv)
        .join(orm.Node, orm.Node.pk == orm.Connection.node_pk)
        .where(orm.Node.id == LEG)
        .order_by(orm.Connection.position)
    ).first()
    other = session.scalar(
        select(orm.NetworkVariable.name)
        .join(orm.Node, orm.Node.pk == orm.NetworkVariable.node_pk)
        .where(
            orm.Node.id == target,
            orm.NetworkVariable.name != target_nv,
            orm.NetworkVariable.type == "SNVT_angle_deg",
        )
        .order_by(orm.NetworkVariable.name)
    )
    assert other is not None, "the seeded head has outputs of its own"
    done = ingest(session, [Value(target, other, 1.0), Value(LEG, name, 4.0)])
    assert done.refused == []
    assert (target, target_nv) in done.applied[1].delivered_to
    assert points(session, target, target_nv)[-1][1] == 4.0
    assert points(session, target, other)[-1][1] == 1.0


def test_a_limited_writer_cannot_deliver_beyond_its_reach(session, seeded, snapshot):
    inputs = session.execute(
        select(orm.Node.id, orm.Connection.source_nv)
        .join(orm.Node, orm.Node.pk == orm.Connection.node_pk)
        .join(
            orm.NetworkVariable,
            (orm.NetworkVariable.node_pk == orm.Connection.node_pk)
            & (orm.NetworkVariable.name == orm.Connection.source_nv),
        )
        .where(orm.NetworkVariable.direction == "in", orm.Connection.target_node != orm.Node.id)
    ).first()
    if inputs is None:
        pytest.skip("the seed wires no input onward")
    node_id, name = inputs
    writer = Principal("t", "a writer", frozenset({Scope.write, Scope.read}), (node_id,))
    before = snapshot()
    value = session.scalar(
        select(orm.NetworkVariable.value)
        .join(orm.Node, orm.Node.pk == orm.NetworkVariable.node_pk)
        .where(orm.Node.id == node_id, orm.NetworkVariable.name == name)
    )
    done = ingest(session, [Value(node_id, name, value)], actor=writer)
    assert [(i, type(e), e.issues[0].loc) for i, e in done.refused] == [
        (0, Forbidden, (0, "value"))
    ]
    assert snapshot() == before


def test_times_are_exact_microseconds(session):
    at = utcnow()
    assert from_micros(micros(at)) == at
