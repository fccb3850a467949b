"""The MQTT bridge against the machine's Mosquitto, through a real client (paho-mqtt)."""

from __future__ import annotations

import json
import queue
import secrets
import time
from collections.abc import Iterator
from typing import Any

import httpx
import paho.mqtt.client as mqtt
import pytest
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from lom.access import Scope
from storage.config import Settings
from storage.db import Database
from tests.conftest import make_token
from tests.e2e.conftest import seeded_database, serving
from tests.e2e.test_sims_live import wait_for

pytestmark = pytest.mark.e2e
BROKER = ("127.0.0.1", 1883)
WAIT_S = 20.0


class Broker:
    """A paho client keeping what arrives, by topic."""

    def __init__(self, *topics: str) -> None:
        self.got: queue.Queue[tuple[str, Any, Any]] = queue.Queue()
        self.seen: list[tuple[str, Any, Any]] = []
        self.client = mqtt.Client(
            mqtt.CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv5, client_id=secrets.token_hex(6)
        )
        self.client.on_message = self._on_message
        self.client.connect(*BROKER)
        self.client.loop_start()
        for topic in topics:
            self.client.subscribe(topic, qos=1)
        time.sleep(0.2)  # the subscriptions reach the broker

    def _on_message(self, _client: Any, _userdata: Any, message: Any) -> None:
        props = getattr(message.properties, "CorrelationData", None)
        self.got.put((message.topic, json.loads(message.payload), props))

    def wait(self, match, what: str) -> tuple[str, Any, Any]:
        """The first message so far that ``match``es, waiting for it; nothing is thrown away
        (messages on two topics may come in either order)."""
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline:
            while not self.got.empty():
                self.seen.append(self.got.get())
            for found in self.seen:
                if match(*found):
                    return found
            time.sleep(0.05)
        raise AssertionError(f"never received {what}; got {self.seen[-5:]}")

    def set(self, topic: str, payload: Any, *, token: str | None, reply: str) -> bytes:
        properties = Properties(PacketTypes.PUBLISH)
        properties.ResponseTopic = reply
        properties.CorrelationData = secrets.token_bytes(4)
        if token is not None:
            properties.UserProperty = ("authorization", f"Bearer {token}")
        self.client.publish(topic, json.dumps(payload), qos=1, properties=properties)
        return properties.CorrelationData

    def close(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()


@pytest.fixture(scope="module")
def bridged(backend, tmp_path_factory) -> Iterator[tuple[Any, str, dict[str, str]]]:
    prefix = f"lomtest{secrets.token_hex(4)}"  # the broker is the machine's: keep to our own
    with (
        seeded_database(backend, tmp_path_factory.mktemp("mqtt")) as url,
        serving(url, LOM_MQTT_URL=f"mqtt://{BROKER[0]}:{BROKER[1]}", LOM_MQTT_PREFIX=prefix) as s,
    ):
        wait_for(lambda: httpx.get(f"{s}/api/v1/health").json()["mqtt"] == "leading")
        database = Database.open(Settings(database_url=url))
        tokens = {
            "write": make_token(database, "mqtt writer", [Scope.write]),
            "read": make_token(database, "mqtt reader", [Scope.read]),
            "lab": make_token(database, "lab only", [Scope.write], node_prefixes=["lab-"]),
            "gateway": make_token(
                database, "r3's gateway", [Scope.report], node_prefixes=["elma-leg-r3"]
            ),
        }
        database.dispose()
        yield s, prefix, tokens


def test_poses_and_values_of_a_running_robot_are_published(bridged):
    server, prefix, _ = bridged
    broker = Broker(f"{prefix}/elma-leg-l1/pose", f"{prefix}/elma-leg-l1/nv/+")
    try:
        with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers) as api:
            run = api.post("/sims", json={"robot": "elma"}).json()["id"]
            assert api.post(f"/sims/{run}/start", json={"speed": 2}).status_code == 200
            topic, pose, _ = broker.wait(lambda t, p, c: t.endswith("/pose"), "a pose")
            assert topic == f"{prefix}/elma-leg-l1/pose"
            assert pose["run"] == run
            assert {"alpha", "beta", "contact", "foot", "t"} <= set(pose)
            topic, nv, _ = broker.wait(lambda t, p, c: "/nv/" in t, "a value")
            assert nv["source"] == "sim"
            api.post(f"/sims/{run}/stop")
            api.delete(f"/sims/{run}")
    finally:
        broker.close()


def test_a_set_message_lesions_a_leg_as_the_rest_write_would(bridged):
    server, prefix, tokens = bridged
    reply = f"{prefix}/replies/{secrets.token_hex(3)}"
    broker = Broker(reply, f"{prefix}/elma-leg-r2/nv/nviGroundOvr")
    try:
        with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers) as api:
            run = api.post("/sims", json={"robot": "elma"}).json()["id"]
            api.post(f"/sims/{run}/step", json={"ticks": 20})
            key = broker.set(
                f"{prefix}/elma-leg-r2/nv/nviGroundOvr/set",
                {"value": 0.0, "state": 0},
                token=tokens["write"],
                reply=reply,
            )
            _, answer, correlation = broker.wait(lambda t, p, c: t == reply, "the answer")
            assert correlation == key
            assert answer["ok"] is True
            assert answer["value"] == {"value": 0.0, "state": 0}
            _, published, _ = broker.wait(
                lambda t, p, c: t != reply and p["source"] == "mqtt", "the value published"
            )
            assert published["value"] == {"value": 0.0, "state": 0}
            stepped = api.post(f"/sims/{run}/step", json={"ticks": 50}).json()
            (r2,) = [leg for leg in stepped["legs"] if leg["leg"] == "r2"]
            assert r2["contact"] is False
            stored = api.get("/nodes/elma-leg-r2/nv/nviGroundOvr").json()["value"]
            assert stored == {"value": 0.0, "state": 0}
            api.delete(f"/sims/{run}")
    finally:
        broker.close()


def test_a_gateway_reports_an_output_into_its_series(bridged):
    server, prefix, tokens = bridged
    reply = f"{prefix}/replies/{secrets.token_hex(3)}"
    broker = Broker(reply)
    topic = f"{prefix}/elma-leg-r3/nv/nvoAlphaPos/report"
    try:
        broker.set(topic, 12.345, token=tokens["gateway"], reply=reply)
        _, answer, _ = broker.wait(lambda t, p, c: t == reply, "the answer")
        assert answer["ok"] is True
        assert answer["value"] == 12.34  # quantised by its type
        with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers) as api:
            read = api.get("/nodes/elma-leg-r3/nv/nvoAlphaPos")
            assert read.json()["value"] == 12.34
            assert read.headers["etag"] == f'"{answer["etag"]}"'
            points = api.get("/nodes/elma-leg-r3/nv/nvoAlphaPos/series").json()["items"]
            assert points[-1]["value"] == 12.34
            assert points[-1]["source"] == "mqtt"
        for token, where, status, field in (
            ("write", "elma-leg-r3/nv/nvoAlphaPos", 403, None),  # reporting asks report
            ("gateway", "elma-leg-r3/nv/nviGroundOvr", 403, "name"),  # an input is set
            ("gateway", "elma-leg-r2/nv/nvoAlphaPos", 403, "node"),  # beyond its reach
        ):
            broker.seen.clear()  # what came before is another message's answer
            broker.set(f"{prefix}/{where}/report", 1.0, token=tokens[token], reply=reply)
            _, answer, _ = broker.wait(lambda t, p, c: t == reply, f"{where} by {token}")
            assert (answer.get("status"), answer.get("field")) == (status, field), answer
    finally:
        broker.close()


def test_a_burst_of_reports_is_answered_each_in_order_and_kept_each(bridged):
    """Messages that come together are written together: each still answered in the
    order sent, a bad one refused alone, and a variable reported twice kept twice, each
    value published on its own."""
    server, prefix, tokens = bridged
    reply = f"{prefix}/replies/{secrets.token_hex(3)}"
    out = f"{prefix}/elma-leg-r3/nv/nvoBetaPos"
    broker = Broker(reply, out)
    legs = ["nvoAlphaPos", "nvoBetaPos"]
    burst = [(legs[k % 2], float(k)) for k in range(40)] + [("nvoAlphaPos", "high")]
    burst += [("nvoBetaPos", 100.0)]
    try:
        with httpx.Client(base_url=f"{server}/api/v1", headers=server.headers) as api:
            before = len(api.get("/nodes/elma-leg-r3/nv/nvoBetaPos/series").json()["items"])
            sent = [
                broker.set(
                    f"{prefix}/elma-leg-r3/nv/{nv}/report",
                    value,
                    token=tokens["gateway"],
                    reply=reply,
                )
                for nv, value in burst
            ]

            def answered() -> int:
                while not broker.got.empty():
                    broker.seen.append(broker.got.get())
                return sum(1 for t, _, _ in broker.seen if t == reply)

            wait_for(lambda: answered() >= len(burst))
            answers = [(p, c) for t, p, c in broker.seen if t == reply]
            assert [c for _, c in answers] == sent  # each once, in the order sent
            assert [p.get("ok") for p, _ in answers] == [True] * 40 + [None, True]
            assert (answers[40][0]["status"], answers[40][0]["field"]) == (422, "value")
            points = api.get("/nodes/elma-leg-r3/nv/nvoBetaPos/series").json()["items"]
            kept = [p["value"] for p in points[before:]]
            assert kept == [float(k) for k in range(1, 40, 2)] + [100.0]
            times = [p["t"] for p in points[before:]]
            assert times == sorted(set(times))  # a time of its own each
            broker.wait(lambda t, p, c: t == out and p["value"] == 100.0, "the last value out")
            published = [p["value"] for t, p, _ in broker.seen if t == out]
            assert published[-21:] == kept  # each value out on its own, in order
    finally:
        broker.close()


@pytest.mark.parametrize(
    ("token", "topic", "payload", "status", "field"),
    [
        (None, "elma-leg-r2/nv/nviGroundOvr", {"value": 0.0, "state": 0}, 401, None),
        ("bogus", "elma-leg-r2/nv/nviGroundOvr", {"value": 0.0, "state": 0}, 401, None),
        ("read", "elma-leg-r2/nv/nviGroundOvr", {"value": 0.0, "state": 0}, 403, None),
        ("lab", "elma-leg-r2/nv/nviGroundOvr", {"value": 0.0, "state": 0}, 403, "node"),
        ("write", "elma-leg-r2/nv/nviGroundOvr", {"value": "high", "state": 0}, 422, "value.value"),
        ("write", "elma-leg-r2/nv/nvoAlphaPos", 1.0, 409, "name"),
        ("write", "no-such-node/nv/nviX", 1.0, 404, None),
    ],
)
def test_a_bad_set_is_answered_with_a_problem_and_changes_nothing(
    bridged, token, topic, payload, status, field
):
    server, prefix, tokens = bridged
    reply = f"{prefix}/replies/{secrets.token_hex(3)}"
    broker = Broker(reply)
    try:
        before = httpx.get(f"{server}/api/v1/nodes/elma-leg-r2").headers["etag"]
        broker.set(f"{prefix}/{topic}/set", payload, token=tokens.get(token, token), reply=reply)
        _, answer, _ = broker.wait(lambda t, p, c: t == reply, "the answer")
        assert answer["status"] == status, answer
        if field is not None:
            assert answer["field"] == field
        assert httpx.get(f"{server}/api/v1/nodes/elma-leg-r2").headers["etag"] == before
    finally:
        broker.close()


def test_two_processes_publish_each_event_once_and_take_each_set_once(backend, tmp_path):
    prefix = f"lomtest{secrets.token_hex(4)}"
    env = {"LOM_MQTT_URL": f"mqtt://{BROKER[0]}:{BROKER[1]}", "LOM_MQTT_PREFIX": prefix}
    with (
        seeded_database(backend, tmp_path) as url,
        serving(url, **env) as one,
        serving(url, **env) as two,
    ):

        def states() -> list[str]:
            return sorted(httpx.get(f"{s}/api/v1/health").json()["mqtt"] for s in (one, two))

        wait_for(lambda: states() == ["connected", "leading"])
        reply = f"{prefix}/replies/x"
        lamp = f"{prefix}/lab-light-1/nv/nviLamp"
        broker = Broker(reply, lamp)
        try:
            for level in (10.0, 20.0, 30.0):
                broker.set(
                    f"{lamp}/set", {"value": level, "state": 1}, token=one.token, reply=reply
                )
            time.sleep(2.0)  # anything doubled would have come by now
            got = []
            while not broker.got.empty():
                got.append(broker.got.get())
        finally:
            broker.close()
        answers = [p for t, p, _ in got if t == reply]
        published = [p["value"]["value"] for t, p, _ in got if t == lamp]
        assert len(answers) == 3
        assert all(a["ok"] for a in answers)
        assert published == [10.0, 20.0, 30.0]


def test_sets_sent_while_the_bridge_changes_hands_are_each_answered_once_in_order(
    backend, tmp_path
):
    """The bridge's holder dies; sets sent before, while nobody holds the lease and after
    the next process took it are every one written and answered once, in the order sent."""
    prefix = f"lomtest{secrets.token_hex(4)}"
    env = {"LOM_MQTT_URL": f"mqtt://{BROKER[0]}:{BROKER[1]}", "LOM_MQTT_PREFIX": prefix}
    reply = f"{prefix}/replies/x"
    lamp = f"{prefix}/lab-light-1/nv/nviLamp"
    with (
        seeded_database(backend, tmp_path) as url,
        serving(url, **env) as one,
        serving(url, **env) as two,
    ):

        def state(server: Any) -> str | None:
            try:
                return str(httpx.get(f"{server}/api/v1/health").json()["mqtt"])
            except httpx.TransportError:
                return None

        wait_for(lambda: sorted(str(state(s)) for s in (one, two)) == ["connected", "leading"])
        leader, heir = (one, two) if state(one) == "leading" else (two, one)
        broker = Broker(reply, lamp)
        sent: list[bytes] = []

        def send(levels: range) -> None:
            for level in levels:
                sent.append(
                    broker.set(
                        f"{lamp}/set",
                        {"value": float(level), "state": 1},
                        token=one.token,
                        reply=reply,
                    )
                )

        def answered() -> int:
            while not broker.got.empty():
                broker.seen.append(broker.got.get())
            return sum(1 for t, _, _ in broker.seen if t == reply)

        try:
            send(range(1, 11))
            wait_for(lambda: answered() >= 10)
            leader.process.kill()  # dies holding the lease
            leader.process.wait(10)
            send(range(11, 21))  # nobody holds the lease yet
            wait_for(lambda: state(heir) == "leading")
            send(range(21, 31))
            wait_for(lambda: answered() >= 30, seconds=30)
            time.sleep(2.0)  # anything doubled would have come by now
            answered()
        finally:
            broker.close()
    answers = [(p, c) for t, p, c in broker.seen if t == reply]
    assert [c for _, c in answers] == sent  # each once, in the order sent
    assert all(p["ok"] for p, _ in answers), answers
    assert [p["value"]["value"] for p, _ in answers] == [float(i) for i in range(1, 31)]
    # out, a value may come twice across the change (at least once): its id tells repeats
    published = {p["id"]: p["value"]["value"] for t, p, _ in broker.seen if t == lamp}
    assert list(published) == sorted(published)
    assert list(published.values()) == [float(i) for i in range(1, 31)]
