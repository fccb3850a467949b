"""Network variables: read any, write inputs, pass values along connections."""

import pytest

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
    # a value, not a model edit: the history holds the node's making alone
    history = (await client.get(f"/nodes/{light['id']}/history")).json()["items"]
    assert [entry["model"] for entry in history] == ["node"]
    read = await client.get(f"/nodes/{light['id']}")
    assert read.headers["etag"] == response.headers["etag"]
    assert read.json()["revision"] == light["revision"] + 1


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


async def test_a_node_reports_its_outputs_checked_and_delivered(client, database, app, snapshot):
    from lom.access import Scope
    from tests.conftest import api_client, make_token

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
    # a gateway's token: it reports the outputs of its node, and reaches nothing else
    gateway = make_token(database, "gw", [Scope.report], node_prefixes=[source["id"]])
    async with api_client(app, gateway) as device:
        answer = await device.post(
            "/values", json=[{"node": source["id"], "nv": "nvoLevel", "value": 12.345}]
        )
        assert answer.status_code == 200, answer.text
        assert answer.json()["applied"] == 1
        got = await device.get(f"/nodes/{source['id']}/nv/nvoLevel")
        assert got.json()["value"] == pytest.approx(12.34)  # quantised to the type's 0.02
        assert got.headers["etag"] == f'"{answer.json()["etags"][source["id"]]}"'
        # delivered by the network, beyond the gateway's reach
        delivered = await client.get(f"/nodes/{target['id']}/nv/nviLevel")
        assert delivered.json()["value"] == pytest.approx(12.34)
        before = snapshot()
        refused = await device.post(
            "/values",
            json=[
                {"node": source["id"], "nv": "nviCmd", "value": 1.0},
                {"node": source["id"], "nv": "nvoLevel", "value": 999.0},
                {"node": source["id"], "nv": "nope", "value": 1},
                {"node": target["id"], "nv": "nviLevel", "value": 1.0},
            ],
        )
        # nothing applied: one problem, each item's own under refused
        assert refused.status_code == 422, refused.text
        assert refused.headers["content-type"] == "application/problem+json"
        assert problem_fields(refused) == ["[0].nv", "[1].value", "[2].nv", "[3].node"]
        assert [(r["index"], r["status"], r["field"]) for r in refused.json()["refused"]] == [
            (0, 403, "[0].nv"),
            (1, 422, "[1].value"),
            (2, 404, "[2].nv"),
            (3, 404, "[3].node"),
        ]
        assert snapshot() == before
