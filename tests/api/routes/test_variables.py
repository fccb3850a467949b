"""Network variables: read any, write inputs, pass values along connections."""

import pytest

from lom.errors import LomError
from tests.factories import block, create, nv, problem_fields

pytestmark = pytest.mark.anyio
ON = {"value": 100.0, "state": 1}


async def _light(client):
    return await create(client, blocks=[block("lamp", nv("nviLamp"), nv("nvoLampFb", "out"))])


async def test_list_and_read_variables_with_their_block(client):
    light = await _light(client)
    listed = (await client.get(f"/nodes/{light['id']}/nv")).json()["items"]
    assert [(v["name"], v["block"]) for v in listed] == [("nviLamp", "lamp"), ("nvoLampFb", "lamp")]
    one = (await client.get(f"/nodes/{light['id']}/nv/nviLamp")).json()
    assert one["type"] == "SNVT_switch"
    assert one["updated_at"] is None


async def test_write_an_input_validates_quantises_and_stamps(client):
    light = await _light(client)
    response = await client.put(
        f"/nodes/{light['id']}/nv/nviLamp", json={"value": {"value": 50.3, "state": 1}}
    )
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["value"] == {"value": 50.5, "state": 1}
    assert body["updated_at"] is not None
    assert body["delivered_to"] == []
    history = (await client.get(f"/nodes/{light['id']}/history")).json()["items"]
    assert history[-1]["model"] == "control"


async def test_output_variables_refuse_writes(client, snapshot):
    light = await _light(client)
    before = snapshot()
    response = await client.put(f"/nodes/{light['id']}/nv/nvoLampFb", json={"value": ON})
    assert response.status_code == 409
    assert problem_fields(response) == ["name"]
    assert snapshot() == before


@pytest.mark.parametrize(
    ("value", "field"),
    [({"value": 101, "state": 1}, "value.value"), ({"value": 1}, "value.state"), ("on", "value")],
)
async def test_bad_values_name_the_field_and_change_nothing(client, snapshot, value, field):
    light = await _light(client)
    before = snapshot()
    response = await client.put(f"/nodes/{light['id']}/nv/nviLamp", json={"value": value})
    assert response.status_code == 422
    assert problem_fields(response) == [field]
    assert snapshot() == before


async def test_unknown_variable_is_404(client):
    light = await _light(client)
    assert (await client.get(f"/nodes/{light['id']}/nv/nviNope")).status_code == 404
    assert (
        await client.put(f"/nodes/{light['id']}/nv/nviNope", json={"value": ON})
    ).status_code == 404


async def test_a_write_passes_along_connections(client):
    lamp_a = await _light(client)
    lamp_b = await _light(client)
    switch = await create(
        client,
        blocks=[
            block(
                "panel",
                nv(
                    "nviLights",
                    connections=[
                        {"node": lamp_a["id"], "nv": "nviLamp"},
                        {"node": lamp_b["id"], "nv": "nviLamp"},
                    ],
                ),
            )
        ],
    )
    response = await client.put(f"/nodes/{switch['id']}/nv/nviLights", json={"value": ON})
    assert response.status_code == 200, response.text
    assert response.json()["delivered_to"] == [
        {"node": lamp_a["id"], "nv": "nviLamp"},
        {"node": lamp_b["id"], "nv": "nviLamp"},
    ]
    for lamp in (lamp_a, lamp_b):
        got = (await client.get(f"/nodes/{lamp['id']}/nv/nviLamp")).json()
        assert got["value"] == ON
        assert got["updated_at"] is not None


async def test_connections_must_reach_an_input_of_the_same_type(client, snapshot):
    lamp = await _light(client)
    before = snapshot()
    cases = [
        ({"node": "missing", "nv": "nviLamp"}, "node"),
        ({"node": lamp["id"], "nv": "nviNope"}, "nv"),
        ({"node": lamp["id"], "nv": "nvoLampFb"}, "nv"),
    ]
    for target, field in cases:
        response = await client.post(
            "/nodes",
            json={
                "id": "switch",
                "name": "s",
                "lom": {
                    "control": {
                        "blocks": [block("panel", nv("nvoOut", "out", connections=[target]))]
                    }
                },
            },
        )
        assert response.status_code == 422, response.text
        assert problem_fields(response) == [
            f"lom.control.blocks[0].network_variables[0].connections[0].{field}"
        ]
    wrong_type = await client.post(
        "/nodes",
        json={
            "id": "switch",
            "name": "s",
            "lom": {
                "control": {
                    "blocks": [
                        block(
                            "panel",
                            nv(
                                "nvoOut",
                                "out",
                                "SNVT_count",
                                connections=[{"node": lamp["id"], "nv": "nviLamp"}],
                            ),
                        )
                    ]
                }
            },
        },
    )
    assert wrong_type.status_code == 422
    assert snapshot() == before


async def test_a_fed_variable_cannot_be_removed_or_retyped(client, snapshot):
    lamp = await _light(client)
    await create(
        client,
        blocks=[
            block("panel", nv("nvoOut", "out", connections=[{"node": lamp["id"], "nv": "nviLamp"}]))
        ],
    )
    before = snapshot()
    response = await client.put(
        f"/nodes/{lamp['id']}/lom/control",
        json={"blocks": [block("lamp", nv("nviLamp", type_="SNVT_count"))]},
    )
    assert response.status_code == 409
    assert snapshot() == before


async def test_a_node_reports_its_outputs_checked_and_delivered(client, database, snapshot):
    from storage.nodes import variables

    target = await create(client, blocks=[block("b", nv("nviLevel", "in", "SNVT_angle_deg"))])
    source = await create(
        client,
        blocks=[
            block(
                "b",
                nv(
                    "nvoLevel",
                    "out",
                    "SNVT_angle_deg",
                    connections=[{"node": target["id"], "nv": "nviLevel"}],
                ),
                nv("nviCmd", "in", "SNVT_angle_deg"),
            )
        ],
    )
    with database.write() as s:
        tag = variables.report_outputs(s, source["id"], {"nvoLevel": 12.345}, source="rest")
    got = await client.get(f"/nodes/{source['id']}/nv/nvoLevel")
    assert got.json()["value"] == pytest.approx(12.34)  # quantised to the type's 0.02
    assert got.headers["etag"] == f'"{tag}"'
    assert (await client.get(f"/nodes/{target['id']}/nv/nviLevel")).json()[
        "value"
    ] == pytest.approx(12.34)
    before = snapshot()
    for bad, field in (
        ({"nviCmd": 1.0}, "nviCmd"),
        ({"nvoLevel": 999.0}, "nvoLevel"),
        ({"nope": 1}, "nope"),
    ):
        with pytest.raises(LomError) as refused, database.write() as s:
            variables.report_outputs(s, source["id"], bad, source="rest")
        assert refused.value.issues[0].loc[0] == field
    assert snapshot() == before
