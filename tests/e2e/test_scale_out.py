"""Three server processes over one PostgreSQL: one answer from all, one leader per run,
every event everywhere, and a leader's death survived."""

from __future__ import annotations

import itertools
import json
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from datetime import UTC, datetime, timedelta
from typing import Any

import httpx
import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.pool import NullPool
from websockets.sync.client import connect

from storage.runtime.leases import LEASE_CLASS
from tests.e2e.conftest import Served, seeded_database, serving
from tests.e2e.test_crash import kill
from tests.e2e.test_sims_live import wait_for

pytestmark = pytest.mark.e2e
MERGE = {"Content-Type": "application/merge-patch+json"}
WAIT_S = 30.0
"""A liveness bound: how long a test waits for what must come, not a performance figure."""


@pytest.fixture(scope="module")
def postgres_url(tmp_path_factory) -> Iterator[str]:
    with seeded_database("postgresql", tmp_path_factory.mktemp("scale")) as url:
        yield url


@pytest.fixture
def own_url(tmp_path) -> Iterator[str]:
    """A database of the test's own: no server of the module's three leads its runs, nor
    claims one whose leader died (they claim every second)."""
    with seeded_database("postgresql", tmp_path) as url:
        yield url


@pytest.fixture(scope="module")
def three(postgres_url) -> Iterator[list[Served]]:
    with ExitStack() as stack:
        yield [stack.enter_context(serving(postgres_url)) for _ in range(3)]


@pytest.fixture
def clients(three) -> Iterator[list[httpx.Client]]:
    with ExitStack() as stack:
        yield [stack.enter_context(client(s)) for s in three]


def client(server: Served) -> httpx.Client:
    return httpx.Client(base_url=f"{server}/api/v1", headers=server.headers, timeout=60)


class Listener:
    """An SSE client on its own thread, keeping ``(id, event, data)`` as they come."""

    def __init__(self, server: Served, path: str, last_id: int | None = None) -> None:
        self.got: list[tuple[int | None, str, dict[str, Any]]] = []
        self.ready = threading.Event()
        self.headers = dict(server.headers)
        if last_id is not None:
            self.headers["Last-Event-ID"] = str(last_id)
        self.url = f"{server}/api/v1{path}"
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        assert self.ready.wait(WAIT_S), "the stream never opened"

    def _run(self) -> None:
        try:
            self._read()
        except httpx.HTTPError:
            if not self.stop.is_set():  # closed by close(): the read it broke is expected
                raise

    def _read(self) -> None:
        with httpx.stream("GET", self.url, headers=self.headers, timeout=60) as response:
            assert response.status_code == 200
            self.response = response
            self.ready.set()
            kind, data, seq = "message", [], None
            for line in response.iter_lines():
                if self.stop.is_set():
                    return
                if line == "":
                    if data:
                        self.got.append((seq, kind, json.loads("\n".join(data))))
                    kind, data, seq = "message", [], None
                elif line.startswith("event:"):
                    kind = line[6:].strip()
                elif line.startswith("id:"):
                    seq = int(line[3:].strip())
                elif line.startswith("data:"):
                    data.append(line[5:].strip())

    def wait(self, check, what: str) -> Any:
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            found = check(self.got)
            if found:
                return found
            time.sleep(0.02)
        raise AssertionError(f"never saw {what}; got {self.got[-5:]}")

    def close(self) -> None:
        self.stop.set()
        self.response.close()  # the reading thread ends at once, not at the next message
        self.thread.join(WAIT_S)


def lamp_write(c: httpx.Client, level: float) -> httpx.Response:
    return c.put("/nodes/lab-light-1/nv/nviLamp", json={"value": {"value": level, "state": 1}})


def test_a_write_through_one_process_is_read_through_the_others_at_once(clients):
    for i in range(6):
        writer = clients[i % 3]
        put = lamp_write(writer, 10.0 * i)
        assert put.status_code == 200, put.text
        for reader in clients:
            assert reader.get("/nodes/lab-light-1").headers["etag"] == put.headers["etag"]
            assert reader.get("/nodes/lab-light-1/nv/nviLamp").json()["value"]["value"] == 10.0 * i


def test_values_through_every_process_make_one_series_read_alike_through_each(clients):
    """Batches of a leg's alpha through each of three processes, interleaved in time: every
    process reads the whole series back, points and rollup buckets alike."""
    start = datetime(2026, 11, 2, 9, 0, tzinfo=UTC)
    sent = []
    for k in range(30):
        t = start + timedelta(seconds=2 * k)
        sent.append((t, float(k)))
        answer = clients[k % 3].post(
            "/values",
            json=[
                {"node": "elma-leg-r2", "nv": "nvoAlphaPos", "value": float(k), "t": t.isoformat()}
            ],
        )
        assert answer.status_code == 200, answer.text
        assert answer.json()["applied"] == 1
    span = {"from": start.isoformat(), "to": (start + timedelta(minutes=1)).isoformat()}
    path = "/nodes/elma-leg-r2/nv/nvoAlphaPos/series"
    reads = [c.get(path, params=span).json()["items"] for c in clients]
    assert reads[0] == reads[1] == reads[2]
    assert [p["value"] for p in reads[0]] == [v for _, v in sent]
    buckets = [
        c.get(path, params={**span, "every": "1m", "agg": "count,mean,first,last"}).json()
        for c in clients
    ]
    assert buckets[0] == buckets[1] == buckets[2]
    (bucket,) = buckets[0]["buckets"]
    assert (bucket["count"], bucket["first"], bucket["last"]) == (30, 0.0, 29.0)
    assert bucket["mean"] == pytest.approx(14.5)


def test_a_route_after_an_adjacency_change_through_one_is_right_through_the_others(clients):
    seminar = {"from": "lab-access", "to": "seminar-room"}
    for c in clients:  # every process holds the graph before the edit
        assert c.get("/routes", params=seminar).json()["cost"] == 13.0
    assert clients[0].patch("/nodes/stairs-1", json={"in_service": False}, headers=MERGE)
    assert [c.get("/routes", params=seminar).json()["cost"] for c in clients] == [15.0] * 3
    assert clients[2].patch("/nodes/stairs-1", json={"in_service": True}, headers=MERGE)
    assert [c.get("/routes", params=seminar).json()["cost"] for c in clients] == [13.0] * 3


def test_an_sse_client_of_one_process_sees_writes_through_the_others_in_order(three):
    a, b, c = three
    listener = Listener(c, "/events?node=lab-light-1")
    try:
        with client(a) as ca, client(b) as cb:
            before = ca.get("/nodes/lab-light-1").json()["revision"]
            levels = [1.0, 2.0, 3.0, 4.0]
            for i, level in enumerate(levels):
                assert lamp_write(ca if i % 2 else cb, level).status_code == 200
            after_writes = cb.get("/nodes/lab-light-1").json()["revision"]
        seen = listener.wait(
            lambda got: (nv := [e for e in got if e[1] == "nv"]) and len(nv) >= 4 and nv,
            "four nv events",
        )
        assert [e[2]["values"]["lab-light-1"]["nviLamp"]["value"] for e in seen] == levels
        ids = [e[0] for e in listener.got]
        assert ids == sorted(ids)
        assert len(set(ids)) == len(ids)
        # values are not model edits: no lom event, the revision moved all the same
        assert [e for e in listener.got if e[1] == "lom"] == []
        assert after_writes == before + len(levels)
    finally:
        listener.close()
    # resumed after the second nv event, from another process: the rest, then live
    after = seen[1][0]
    again = Listener(a, "/events?node=lab-light-1", last_id=after)
    try:
        replayed = again.wait(
            lambda got: (nv := [e for e in got if e[1] == "nv"]) and len(nv) >= 2 and nv,
            "the replay",
        )
        assert [e[2]["values"]["lab-light-1"]["nviLamp"]["value"] for e in replayed] == [3.0, 4.0]
        assert all(e[0] > after for e in again.got)
    finally:
        again.close()


def test_a_run_is_led_by_one_process_and_driven_through_any(three):
    a, b, c = three
    with client(a) as ca, client(b) as cb, client(c) as cc:
        made = ca.post("/sims", json={"robot": "elma-2"})
        assert made.status_code == 201, made.text
        run = made.json()["id"]
        stream = Listener(c, f"/sims/{run}/stream")
        try:
            started = cb.post(f"/sims/{run}/start", json={"speed": 2})  # forwarded to a
            assert started.status_code == 200, started.text
            assert started.json()["state"] == "running"
            poses = stream.wait(
                lambda got: (p := [e for e in got if e[1] == "pose"]) and len(p) >= 10 and p,
                "poses on another process's stream",
            )
            times = [e[2]["t"] for e in poses]
            assert times == sorted(times)
            paused = cc.post(f"/sims/{run}/pause")
            assert paused.status_code == 200
            assert paused.json()["state"] == "paused"
            views = [x.get(f"/sims/{run}").json() for x in (ca, cb, cc)]
            assert {v["state"] for v in views} == {"paused"}
            assert len({v["sim_time_s"] for v in views}) == 1
            # a lesion set through a process that does not lead the run reaches it
            lesion = cc.put(f"/sims/{run}/lesions/r2", json={"contact": "off"})
            assert lesion.status_code == 200, lesion.text
            stepped = cb.post(f"/sims/{run}/step", json={"ticks": 50}).json()
            (r2,) = [leg for leg in stepped["legs"] if leg["leg"] == "r2"]
            assert r2["contact"] is False
            # an error at the leader comes back as the same problem, through any process
            refused = cb.post(f"/sims/{run}/step", json={"ticks": 10**9})
            assert refused.status_code == 422
            assert cc.post(f"/sims/{run}/stop").json()["state"] == "stopped"
            stream.wait(
                lambda got: any(e[1] == "state" and e[2].get("state") == "stopped" for e in got),
                "the stop",
            )
            bw = cc.get(f"/sims/{run}/bandwidth")
            assert bw.status_code == 200, bw.text
            assert cb.delete(f"/sims/{run}").status_code == 204
            assert ca.get(f"/sims/{run}").status_code == 404
        finally:
            stream.close()


def test_killing_the_leader_moves_the_run_to_another_process(own_url):
    engine = create_engine(own_url)

    def samples() -> list[tuple[float, str]]:
        with engine.connect() as conn:
            return [
                (t, node)
                for t, node in conn.execute(
                    text(
                        "SELECT t, node_id FROM pose_samples WHERE site = 'elma' "
                        "ORDER BY t, node_id"
                    )
                )
            ]

    try:
        with (
            serving(own_url) as leader,
            serving(own_url, LOM_SIM_CLAIM_S="0.5") as heir,
            client(leader) as cl,
            client(heir) as ch,
        ):
            run = cl.post("/sims", json={"robot": "elma"}).json()["id"]
            assert cl.post(f"/sims/{run}/start", json={"speed": 4}).status_code == 200
            before = wait_for(lambda: (s := ch.get(f"/sims/{run}").json())["sim_time_s"] > 4 and s)
            kill(leader)
            killed_at = time.monotonic()
            moved = wait_for(
                lambda: (
                    (s := ch.get(f"/sims/{run}").json())["sim_time_s"] > before["sim_time_s"] + 2
                    and s
                )
            )
            took = time.monotonic() - killed_at
            assert moved["state"] == "running"
            assert took < WAIT_S
            ch.post(f"/sims/{run}/stop")
        found = samples()
        legs = {node for _, node in found}
        by_t: dict[float, set[str]] = {}
        for t, node in found:
            by_t.setdefault(t, set()).add(node)
        assert all(nodes == legs for nodes in by_t.values())  # whole frames, no doubles
        times = sorted(by_t)
        steps = [b - a for a, b in itertools.pairwise(times)]
        # one sample a frame on both sides of the move: the heir went on where the
        # persisted state ended, no gap and no overlap
        assert max(steps) == pytest.approx(min(steps), abs=1e-6)
    finally:
        engine.dispose()


def leased(url: str, n: int) -> bool:
    """Whether some process holds the lease of run ``n`` over the database at ``url``."""
    engine = create_engine(url, poolclass=NullPool)
    try:
        with engine.connect() as conn:
            found = conn.execute(
                # this schema's lease of run n only: pg_locks is the whole cluster's, and a
                # server of another test may still be stopping with a run of its own
                text(
                    "SELECT count(*) FROM pg_locks WHERE locktype = 'advisory' AND objsubid = 2"
                    " AND objid = :n AND classid::bigint ="
                    " (hashtext(:lease || current_schema())::bigint & 4294967295)"
                ),
                {"n": n, "lease": LEASE_CLASS},
            )
            return bool(found.scalar_one())
    finally:
        engine.dispose()


@contextmanager
def leader_and_heir(url: str) -> Iterator[tuple[Served, httpx.Client, httpx.Client, str]]:
    """A leader with a new run of elma-2, its client, and the client of an heir that claims
    only every 30 s (a call to the run after the leader died makes it take the run)."""
    with (
        serving(url) as leader,
        serving(url, LOM_SIM_CLAIM_S="30") as heir,
        client(leader) as cl,
        client(heir) as ch,
    ):
        yield leader, cl, ch, cl.post("/sims", json={"robot": "elma-2"}).json()["id"]


def test_a_call_to_a_run_whose_leader_died_is_answered_at_once(own_url):
    """No process has claimed the run yet (claims every 30 s): the call takes it itself."""
    with leader_and_heir(own_url) as (leader, cl, ch, run):
        n = int(run.removeprefix("sim-"))
        assert cl.post(f"/sims/{run}/start", json={"speed": 1}).status_code == 200
        wait_for(lambda: ch.get(f"/sims/{run}").json()["sim_time_s"] > 1)
        assert leased(own_url, n)  # the leader's lease, as the query looks for it
        kill(leader)
        wait_for(lambda: not leased(own_url, n))  # the database has seen the leader go
        paused = ch.post(f"/sims/{run}/pause")
        assert paused.status_code == 200, paused.text
        assert paused.json()["state"] == "paused"
        assert ch.get(f"/sims/{run}").json()["state"] == "paused"
        assert ch.delete(f"/sims/{run}").status_code == 204


def test_uvicorn_workers_behind_one_port_drive_a_run_between_them(own_url):
    """Two workers share a socket, so each request lands on either: half are forwarded."""
    with serving(own_url, workers=2) as both, client(both) as c:
        run = c.post("/sims", json={"robot": "elma-2"}).json()["id"]
        for _ in range(4):
            stepped = c.post(f"/sims/{run}/step", json={"ticks": 25})
            assert stepped.status_code == 200, stepped.text
        assert stepped.json()["ticks"] == 100
        assert c.post(f"/sims/{run}/start", json={"speed": 2}).json()["state"] == "running"
        assert c.post(f"/sims/{run}/pause").json()["state"] == "paused"
        views = {c.get(f"/sims/{run}").json()["sim_time_s"] for _ in range(6)}
        assert len(views) == 1  # every worker says the same of a paused run
        assert c.delete(f"/sims/{run}").status_code == 204


def test_a_websocket_client_of_one_process_sees_writes_through_another_and_resumes(three):
    a, _, c = three
    socket_url = f"ws{c.removeprefix('http')}/api/v1/events/ws?node=lab-light-1"

    def nv_events(ws: Any, count: int) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        while len(out) < count:
            message = json.loads(ws.recv(timeout=WAIT_S))
            if message["event"] == "nv":
                out.append(message)
        return out

    with connect(socket_url) as ws, client(a) as ca:
        for level in (5.0, 6.0):
            assert lamp_write(ca, level).status_code == 200
        first, second = nv_events(ws, 2)
    assert [m["data"]["values"]["lab-light-1"]["nviLamp"]["value"] for m in (first, second)] == [
        5.0,
        6.0,
    ]
    with connect(f"{socket_url}&last_event_id={first['id']}") as ws:
        (again,) = nv_events(ws, 1)
    assert again["id"] == second["id"]


def test_a_step_sent_again_with_its_idempotency_key_runs_once_even_at_a_new_leader(
    own_url,
):
    with leader_and_heir(own_url) as (leader, cl, ch, run):
        n = int(run.removeprefix("sim-"))
        once = {"Idempotency-Key": "step-one"}
        first = ch.post(f"/sims/{run}/step", json={"ticks": 50}, headers=once)  # forwarded
        assert first.status_code == 200, first.text
        assert first.json()["sim_time_s"] == pytest.approx(0.5)
        for again in (ch, cl):  # the same call again, forwarded or at the leader itself
            repeat = again.post(f"/sims/{run}/step", json={"ticks": 50}, headers=once)
            assert repeat.status_code == 200
            assert repeat.json() == first.json()
        assert ch.get(f"/sims/{run}").json()["sim_time_s"] == pytest.approx(0.5)
        second = {"Idempotency-Key": "step-two"}
        stepped = ch.post(f"/sims/{run}/step", json={"ticks": 50}, headers=second)
        assert stepped.json()["sim_time_s"] == pytest.approx(1.0)  # another key: another step
        kill(leader)
        wait_for(lambda: not leased(own_url, n))  # else the heir forwards to nobody, once
        # the heir takes the run from its last saved state, which the step saved with its answer
        repeat = ch.post(f"/sims/{run}/step", json={"ticks": 50}, headers=second)
        assert repeat.status_code == 200, repeat.text
        assert repeat.json()["sim_time_s"] == pytest.approx(1.0)
        assert ch.get(f"/sims/{run}").json()["sim_time_s"] == pytest.approx(1.0)
        bad = ch.post(f"/sims/{run}/step", json={"ticks": 1}, headers={"Idempotency-Key": ""})
        assert bad.status_code == 422
        assert ch.delete(f"/sims/{run}").status_code == 204
