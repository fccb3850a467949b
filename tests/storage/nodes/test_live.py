"""Live values: the same document and rows a full save would leave, a new revision, no history."""

import orjson
import pytest
from sqlalchemy import func, select

from lom.errors import NotFound
from sim_bridge.seed import seed
from storage import nodes, orm
from storage.nodes import live, rows
from storage.types import utcnow


@pytest.fixture
def seeded(session, app):
    seed(session, app.state.services.blobs)


def test_values_land_in_the_document_and_the_rows_alike(session, seeded):
    before = nodes.find(session, "elma-leg-l1")
    history = session.scalar(select(func.count()).select_from(orm.HistoryEntry))
    at = utcnow()

    tags = live.write_values(
        session,
        {
            "elma-leg-l1": {"nvoAlphaPos": 12.345, "nviGroundOvr": {"value": 100, "state": 1}},
            "elma-head": {"nviAlphaPosL1": 12.345},
        },
        at,
    )

    after = nodes.find(session, "elma-leg-l1")
    assert after.revision == before.revision + 1
    assert tags["elma-leg-l1"] == after.etag
    doc = after.doc()
    variables = {
        nv["name"]: nv
        for b in rows.blocks_of(doc["lom"]["control"])
        for nv in b["network_variables"]
    }
    assert variables["nvoAlphaPos"]["value"] == 12.34  # SNVT_angle_deg's 0.02 degree steps
    assert variables["nviGroundOvr"]["value"] == {"value": 100.0, "state": 1}
    row = session.get(orm.Node, after.pk)
    assert orjson.loads(row.document) == rows.document_from_rows(session, row)
    assert row.document[row.lom_offset : -1] == orjson.dumps(doc["lom"])
    assert session.scalar(select(func.count()).select_from(orm.HistoryEntry)) == history


def test_an_unknown_node_or_variable_changes_nothing(session, seeded, snapshot):
    taken = snapshot()
    with pytest.raises(NotFound), session.begin_nested():
        live.write_values(session, {"elma-leg-l1": {"nvoAlphaPos": 1.0}, "nobody": {}}, utcnow())
    with pytest.raises(NotFound), session.begin_nested():
        live.write_values(session, {"elma-leg-l1": {"nvoNothing": 1.0}}, utcnow())
    assert snapshot() == taken


def test_a_value_outside_its_type_is_refused(session, seeded):
    from lom.errors import Invalid

    with pytest.raises(Invalid):
        live.write_values(session, {"elma-leg-l1": {"nvoAlphaPos": 999.0}}, utcnow())
