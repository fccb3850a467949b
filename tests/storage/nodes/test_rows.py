"""A node's document has one form, whichever writer renders it."""

from __future__ import annotations

from datetime import UTC, datetime

import orjson
import pytest

from lom.node import NodeCreate, NodePublic
from storage.nodes import rows
from tests.factories import block, edge, feature, node, nv

AWKWARD = [
    1e-7,
    123456789.125,
    -0.0,
    5e-324,
    1.7976931348623157e308,
    0.1 + 0.2,
    20.0,
    -273.17,
]
"""Floats whose shortest form differs between writers, if any writer differs."""


def public(**fields: object) -> NodePublic:
    made = NodeCreate.model_validate(node(**fields))
    at = datetime(2026, 12, 17, 12, 0, 0, 123456, tzinfo=UTC)
    return NodePublic.model_validate(
        {**made.model_dump(), "revision": 3, "created_at": at, "updated_at": at}
    )


@pytest.mark.parametrize("value", AWKWARD)
def test_an_edited_document_is_written_as_a_validated_one(value):
    lamp = nv("nvoLevel", "out", "UNVT_level", value=value)
    one = public(
        name='Ħall ☃ \u2028 "quoted" \\ back / slash \x01',
        blocks=[block("room", lamp, nv("nviLamp"))],
        features=[feature("urn:f-1", label="Téléphone", position=[value, 0.5, -2.25])],
        edges=[edge("other", difficulty=value if 0 < value < 1e9 else 1.5)],
    )
    document, offset = rows.render(one)
    again, offset_again = rows.render_edited(orjson.loads(document))
    assert again == document
    assert offset_again == offset
