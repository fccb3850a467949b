"""A real uvicorn on a free loopback port, spoken to over HTTP."""

from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest
from alembic.script import ScriptDirectory

from storage.migrate import alembic_config
from tests.e2e.conftest import seeded_database, serving
from tests.e2e.test_sims_live import wait_for

pytestmark = pytest.mark.e2e
STARTUP_SECONDS = 30


def test_health_docs_and_openapi(server):
    health = httpx.get(f"{server}/api/v1/health").json()
    assert health["status"] == "ok"
    assert (
        health["schema_revision"]
        == ScriptDirectory.from_config(alembic_config()).get_current_head()
    )
    assert httpx.get(f"{server}/docs").status_code == 200
    spec = httpx.get(f"{server}/openapi.json").json()
    assert "/api/v1/nodes/{node_id}/lom" in spec["paths"]


def test_health_tells_what_the_background_work_has_done(server, backend):
    with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers) as c:
        body = [{"node": "elma-leg-l1", "nv": "nvoAlphaPos", "value": float(k)} for k in range(5)]
        assert c.post("/values", json=body).json()["applied"] == 5

        def background() -> dict:
            return c.get("/health").json()["background"]

        wait_for(lambda: background()["documents_rendered"] > 0)  # behind its values, once
        writer = c.get("/health").json()["sqlite_writer"]
        if backend == "postgresql":
            assert background()["sqlite_checkpoints"] is None  # no SQLite log to copy
            assert writer is None  # nor one writer at a time
        else:  # SQLite's log is copied in the background, every second by default
            wait_for(lambda: background()["sqlite_pages_checkpointed"] > 0)
            assert background()["sqlite_checkpoints"] > 0
            assert writer["writes"] >= 2  # the batch, and the refresh after it
            assert 0 < writer["held_s"] < 60
            assert writer["timeouts"] == 0


def test_a_server_told_not_to_checkpoint_sqlite_leaves_it_to_sqlite(tmp_path):
    with (
        seeded_database("sqlite", tmp_path) as url,
        serving(url, LOM_SQLITE_CHECKPOINT_S="0") as base,
        httpx.Client(base_url=f"{base}/api/v1", headers=base.headers) as c,
    ):
        body = [{"node": "elma-leg-l1", "nv": "nvoAlphaPos", "value": float(k)} for k in range(5)]
        assert c.post("/values", json=body).json()["applied"] == 5
        wait_for(lambda: c.get("/health").json()["background"]["documents_rendered"] > 0)
        assert c.get("/health").json()["background"]["sqlite_checkpoints"] is None


def test_read_lom_and_revalidate(server):
    with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers) as c:
        first = c.get("/nodes/elma-leg-l1/lom")
        assert first.status_code == 200
        assert "nvoAlphaPos" in first.text
        again = c.get("/nodes/elma-leg-l1/lom", headers={"If-None-Match": first.headers["etag"]})
        assert again.status_code == 304


def test_two_writers_with_the_same_if_match_one_wins(server):
    with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers) as c:
        tag = c.get("/nodes/lab-store").headers["etag"]

    def write(name: str) -> int:
        with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers) as c:
            return c.patch(
                "/nodes/lab-store",
                json={"name": name},
                headers={"If-Match": tag, "content-type": "application/json"},
            ).status_code

    with ThreadPoolExecutor(2) as pool:
        statuses = sorted(pool.map(write, ["first", "second"]))
    assert statuses == [200, 412]


def test_many_concurrent_writers_lose_no_update(server):
    with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers) as c:
        start = c.get("/nodes/seminar-room").json()["revision"]

    def writes(worker: int) -> list[int]:
        with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers, timeout=30) as c:
            return [
                c.patch(
                    "/nodes/seminar-room",
                    json={"location": {"x": worker + i / 10}},
                    headers={"content-type": "application/json"},
                ).status_code
                for i in range(5)
            ]

    with ThreadPoolExecutor(6) as pool:
        statuses = [s for batch in pool.map(writes, range(6)) for s in batch]
    assert statuses == [200] * 30
    with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers) as c:
        assert c.get("/nodes/seminar-room").json()["revision"] == start + 30
        history = c.get("/nodes/seminar-room/history", params={"limit": 1000}).json()["items"]
        assert [h["revision"] for h in history] == list(range(1, start + 31))


def test_bad_input_over_http_is_problem_json(server):
    response = httpx.post(
        f"{server}/api/v1/nodes", content=b"{", headers={"content-type": "application/json"}
    )
    assert response.status_code == 400
    assert response.headers["content-type"] == "application/problem+json"


def test_fast_reads_see_every_commit_and_refuse_bad_ids(server):
    with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers) as c:
        before = c.get("/nodes/lab-bench-west")
        written = c.patch(
            "/nodes/lab-bench-west",
            json={"name": "West bench (moved)"},
            headers={"content-type": "application/json"},
        )
        after = c.get("/nodes/lab-bench-west")
        assert after.json()["name"] == "West bench (moved)"
        assert after.headers["etag"] == written.headers["etag"] != before.headers["etag"]
        lom = c.get("/nodes/lab-bench-west/lom", headers={"If-None-Match": before.headers["etag"]})
        assert lom.status_code == 200
        missing = c.get("/nodes/nobody/lom")
        assert missing.status_code == 404
        assert missing.headers["content-type"] == "application/problem+json"
        bad = c.get("/nodes/Not_A_Slug")
        assert bad.status_code == 422
        assert bad.json()["field"] == "node_id"


def test_a_connection_and_a_rename_of_its_target_never_both_win(server):
    """Checked and written under row locks: one of the two racing writes must lose."""
    api = f"{server}/api/v1"
    switch = {"type": "SNVT_switch"}
    for i in range(8):
        target = f"race-lamp-{i}"
        with httpx.Client(base_url=api, headers=server.headers) as c:
            assert (
                c.post(
                    "/nodes",
                    json={
                        "id": target,
                        "name": "lamp",
                        "lom": {
                            "control": {
                                "blocks": [
                                    {
                                        "name": "lamp",
                                        "network_variables": [
                                            {"name": "nviLamp", "direction": "in", **switch}
                                        ],
                                    }
                                ]
                            }
                        },
                    },
                ).status_code
                == 201
            )

        def rename(target: str = target) -> int:
            with httpx.Client(base_url=api, headers=server.headers, timeout=30) as c:
                return c.put(
                    f"/nodes/{target}/lom/control",
                    json={
                        "blocks": [
                            {
                                "name": "lamp",
                                "network_variables": [
                                    {"name": "nviOther", "direction": "in", **switch}
                                ],
                            }
                        ]
                    },
                ).status_code

        def connect(target: str = target, i: int = i) -> int:
            with httpx.Client(base_url=api, headers=server.headers, timeout=30) as c:
                return c.post(
                    "/nodes",
                    json={
                        "id": f"race-switch-{i}",
                        "name": "switch",
                        "lom": {
                            "control": {
                                "blocks": [
                                    {
                                        "name": "panel",
                                        "network_variables": [
                                            {
                                                "name": "nvoOut",
                                                "direction": "out",
                                                **switch,
                                                "connections": [{"node": target, "nv": "nviLamp"}],
                                            }
                                        ],
                                    }
                                ]
                            }
                        },
                    },
                ).status_code

        with ThreadPoolExecutor(2) as pool:
            renamed, connected = pool.submit(rename), pool.submit(connect)
            statuses = (renamed.result(), connected.result())
        assert not (statuses[0] == 200 and statuses[1] == 201), statuses
        assert all(s in (200, 201, 409, 422) for s in statuses), statuses


def test_the_access_log_in_either_format_carries_time_and_level(backend, tmp_path):
    import json
    import re
    import time

    from tests.e2e.conftest import seeded_database, serving

    with seeded_database(backend, tmp_path) as url:
        for log_format in ("json", "text"):
            with serving(url, LOM_ACCESS_LOG="true", LOM_LOG_FORMAT=log_format) as base:
                httpx.get(f"{base}/api/v1/health", headers={"X-Request-ID": "probe-1"})
                time.sleep(0.2)
                lines = [line for line in base.output.read_text().splitlines() if "probe-1" in line]
            assert len(lines) == 1, lines
            if log_format == "json":
                line = json.loads(lines[0])
                assert (line["level"], line["path"], line["status"]) == (
                    "INFO",
                    "/api/v1/health",
                    200,
                )
                assert line["time"].endswith("Z")
            else:
                assert re.fullmatch(
                    r"\S+Z INFO lom\.access GET /api/v1/health 200 [\d.]+ ms 127\.0\.0\.1 "
                    r"id=probe-1",
                    lines[0],
                )
