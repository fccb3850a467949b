"""Values in: how many a second one server takes through POST /values and through MQTT.

A building of ``--nodes`` rooms (bench/_site.py), each reporting its
``nvoTemp`` (SNVT_temp_p).  Ours, one uvicorn worker over SQLite and over
PostgreSQL: ``--clients`` clients post batches of ``--batch`` values for
``--seconds`` (each value checked, quantised, kept as the variable's current
value and appended to its series and rollups); the latency of each batch,
from sending it to its answer, is how long its values take to be readable
(they are committed when it is answered).  Then the MQTT bridge (if a broker
answers on 127.0.0.1:1883): ``--messages`` report messages at QoS 1, timed
from the first sent to the last answered, at most 500 unanswered at a time.

The floor, measured in the same run on the same machine: the same rows
(series, time, number, value, source) written into a bare table, by psycopg's
``COPY`` into PostgreSQL and by sqlite3's ``executemany`` into SQLite (a
table keyed the same way, without a rowid), in transactions of one batch.
Targets (issue 21): 50,000 values/s on PostgreSQL and 30,000 on SQLite, at
least 0.3 of the floor, and a p99 from acceptance to readable under 100 ms.

After the server, one writer in this process calls the storage service
(storage.values.ingest) for ``--seconds``, a batch at a time, each in a
transaction of its own: HTTP, JSON and the server's other work left out.
Its figures move with the storage work alone, and vary less from run to
run, so they are the ones to compare before and after a change to it.

    python bench/ingest.py [--nodes 2000] [--seconds 10] [--batch 500] [--clients 4]
                           [--messages 2000] [--backend both] [--no-mqtt]

``--no-mqtt`` serves without the bridge (and sends no MQTT): its client
shares the worker's CPU, so POST /values alone is measured that way.
"""

from __future__ import annotations

import argparse
import json
import secrets
import socket
import sqlite3
import statistics
import sys
import tempfile
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from bench import _smoke as smoke  # noqa: E402
from bench._databases import PG_ADMIN, database  # noqa: E402
from bench._servers import admin_token, lom_server  # noqa: E402
from bench._site import OUT, node_id  # noqa: E402

VARIABLE = "nvoTemp"
BROKER = ("127.0.0.1", 1883)
WINDOW = 500
"""Reports one MQTT client keeps unanswered at most: a broker queues a client's messages
up to a limit (mosquitto's ``max_queued_messages``, 1,000) and drops the rest."""


def batches(nodes: int, size: int, seed: int) -> Any:
    """Endless batches of values: each node's temperature, stamped when its batch is made
    (as a gateway stamps its readings; ``seed`` microseconds apart from another client's)."""
    k = 0
    while True:
        now = datetime.now(UTC) + timedelta(microseconds=seed)
        items = []
        for j in range(size):
            i = (k * size + j) % nodes
            t = now + timedelta(microseconds=j // nodes * 10)  # a node twice: apart
            items.append(
                {
                    "node": node_id(i),
                    "nv": VARIABLE,
                    "value": round(18 + (i % 60) / 10 + (k % 7) / 100, 2),
                    "t": t.isoformat(),
                }
            )
        yield items
        k += 1


def post_values(base: str, token: str, args: argparse.Namespace) -> dict[str, float]:
    """``--clients`` clients posting batches for ``--seconds``: values/s and latencies."""
    latencies: list[float] = []
    applied = [0]
    errors = [0]
    lock = threading.Lock()
    deadline = time.monotonic() + args.seconds

    def client(seed: int) -> None:
        made = batches(args.nodes, args.batch, seed)
        with httpx.Client(
            base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=60
        ) as c:
            while time.monotonic() < deadline:
                body = next(made)
                sent = time.perf_counter()
                answer = c.post("/api/v1/values", json=body)
                took = time.perf_counter() - sent
                with lock:
                    if answer.status_code == 200 and not answer.json()["refused"]:
                        applied[0] += answer.json()["applied"]
                        latencies.append(took)
                    else:
                        errors[0] += 1

    began = time.perf_counter()
    threads = [threading.Thread(target=client, args=(n,)) for n in range(args.clients)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    elapsed = time.perf_counter() - began
    latencies.sort()
    return {
        "values_per_s": applied[0] / elapsed,
        "p50_ms": 1000 * statistics.median(latencies) if latencies else float("nan"),
        "p99_ms": 1000 * latencies[int(0.99 * (len(latencies) - 1))] if latencies else float("nan"),
        "errors": float(errors[0]),
    }


def ingest_in_process(url: str, args: argparse.Namespace) -> dict[str, float]:
    """One writer calling the storage service for ``--seconds``: values/s, and the time of
    a batch's transaction, from its start to its commit."""
    from lom.access import SYSTEM
    from storage import values
    from storage.config import Settings
    from storage.db import Database

    database = Database.open(Settings(database_url=url))
    made = batches(args.nodes, args.batch, args.clients)  # apart from the clients' times
    took: list[float] = []
    applied = 0
    try:
        deadline = time.monotonic() + args.seconds
        began = time.perf_counter()
        while time.monotonic() < deadline:
            items = [
                values.Value(i["node"], i["nv"], i["value"], datetime.fromisoformat(i["t"]))
                for i in next(made)
            ]
            start = time.perf_counter()
            with database.write() as session:
                outcome = values.ingest(
                    session,
                    items,
                    actor=SYSTEM,
                    may_set=values.BOTH,
                    source="rest",
                    now=datetime.now(UTC),
                    max_future=timedelta(seconds=60),
                )
            took.append(time.perf_counter() - start)
            if outcome.refused:
                raise SystemExit(f"values.ingest refused {outcome.refused[0]}")
            applied += len(outcome.applied)
        elapsed = time.perf_counter() - began
    finally:
        database.dispose()
    took.sort()
    return {
        "values_per_s": applied / elapsed,
        "p50_ms": 1000 * statistics.median(took),
        "p99_ms": 1000 * took[int(0.99 * (len(took) - 1))],
    }


def broker_answers() -> bool:
    try:
        with socket.create_connection(BROKER, timeout=1):
            return True
    except OSError:
        return False


def mqtt_values(base: str, token: str, prefix: str, args: argparse.Namespace) -> float:
    """``--messages`` report messages at QoS 1: values/s from the first sent to the last
    answered."""
    import paho.mqtt.client as mqtt

    deadline = time.monotonic() + 60
    while httpx.get(f"{base}/api/v1/health").json().get("mqtt") != "leading":
        if time.monotonic() > deadline:
            raise SystemExit("the MQTT bridge never took the lease")
        time.sleep(0.2)
    answered = threading.Event()
    got = [0, 0]

    def on_message(client: Any, userdata: Any, message: Any) -> None:
        got[0] += 1
        if not json.loads(message.payload).get("ok"):
            got[1] += 1
        if got[0] >= args.messages:
            answered.set()

    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv5)
    client.on_message = on_message
    client.connect(*BROKER)
    client.loop_start()
    client.subscribe(f"{prefix}/+/nv/+/report/result", qos=1)
    time.sleep(0.5)
    began = time.perf_counter()
    for k in range(args.messages):
        while k - got[0] >= WINDOW and time.monotonic() < deadline + 60:
            time.sleep(0.001)  # a gateway's window of reports unanswered
        node = node_id(k % args.nodes)
        payload = json.dumps({"value": round(18 + (k % 60) / 10, 2), "token": token})
        client.publish(f"{prefix}/{node}/nv/{VARIABLE}/report", payload, qos=1)
    finished = answered.wait(timeout=max(60, args.messages / 50))
    elapsed = time.perf_counter() - began
    client.loop_stop()
    client.disconnect()
    if not finished:
        print(f"    MQTT: only {got[0]} of {args.messages} answered in {elapsed:.0f} s")
    if got[1]:
        print(f"    MQTT: {got[1]} refused")
    return got[0] / elapsed


def floor_rows(count: int) -> list[tuple[int, int, float, str, str]]:
    base = 1_767_225_600_000_000
    return [
        (k % 2000, base + k, 18 + (k % 60) / 10, json.dumps(18 + (k % 60) / 10), "rest")
        for k in range(count)
    ]


def floor_sqlite(work: Path, count: int, batch: int) -> float:
    connection = sqlite3.connect(work / "floor.db", isolation_level=None)
    connection.execute("PRAGMA journal_mode=WAL")
    connection.execute("PRAGMA synchronous=NORMAL")
    connection.execute(
        "CREATE TABLE points (series INTEGER, t_us INTEGER, num REAL, value TEXT, "
        "source TEXT, PRIMARY KEY (series, t_us)) WITHOUT ROWID"
    )
    rows = floor_rows(count)
    began = time.perf_counter()
    for i in range(0, count, batch):
        connection.execute("BEGIN")
        connection.executemany("INSERT INTO points VALUES (?, ?, ?, ?, ?)", rows[i : i + batch])
        connection.execute("COMMIT")
    elapsed = time.perf_counter() - began
    connection.close()
    return count / elapsed


def floor_postgres(count: int, batch: int) -> float:
    import psycopg
    from sqlalchemy.engine import make_url

    url = make_url(PG_ADMIN).set(drivername="postgresql").render_as_string(hide_password=False)
    table = f"bench_floor_{secrets.token_hex(4)}"
    rows = floor_rows(count)
    with psycopg.connect(url) as connection:
        connection.execute(
            f"CREATE TABLE {table} (series int, t_us bigint, num float8, value jsonb, "
            "source text, PRIMARY KEY (series, t_us))"
        )
        connection.commit()
        try:
            began = time.perf_counter()
            for i in range(0, count, batch):
                with (
                    connection.cursor() as cursor,
                    cursor.copy(f"COPY {table} FROM STDIN") as copy,
                ):
                    for row in rows[i : i + batch]:
                        copy.write_row(row)
                connection.commit()
            elapsed = time.perf_counter() - began
        finally:
            connection.execute(f"DROP TABLE {table}")
            connection.commit()
    return count / elapsed


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--nodes", type=int, default=2000)
    parser.add_argument("--seconds", type=float, default=10)
    parser.add_argument("--batch", type=int, default=500)
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--messages", type=int, default=2000)
    parser.add_argument("--backend", choices=["sqlite", "postgresql", "both"], default="both")
    parser.add_argument(
        "--no-mqtt",
        action="store_true",
        help="serve without the MQTT bridge, which shares the worker's CPU with POST /values",
    )
    args = smoke.parse(parser, nodes=50, seconds=1, batch=50, clients=1, messages=20)
    backends = ["sqlite", "postgresql"] if args.backend == "both" else [args.backend]
    OUT.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(dir=OUT))
    mqtt = not args.no_mqtt and broker_answers()
    results: dict[str, dict[str, float]] = {}
    for backend in backends:
        prefix = f"lom-bench-{secrets.token_hex(3)}"
        with database(backend, work, nodes=args.nodes, name="ingest") as url:
            env = {"LOM_DATABASE_URL": url}
            if mqtt:
                broker = f"mqtt://{BROKER[0]}:{BROKER[1]}"
                env |= {"LOM_MQTT_URL": broker, "LOM_MQTT_PREFIX": prefix}
            token = admin_token(url)
            with lom_server(env) as base:
                results[backend] = post_values(base, token, args)
                if mqtt:
                    results[backend]["mqtt_values_per_s"] = mqtt_values(base, token, prefix, args)
            alone = ingest_in_process(url, args)
            results[backend] |= {f"alone_{name}": figure for name, figure in alone.items()}
        count = max(args.batch * 4, min(200_000, int(results[backend]["values_per_s"] * 3)))
        results[backend]["floor_per_s"] = (
            floor_sqlite(work, count, args.batch)
            if backend == "sqlite"
            else floor_postgres(count, args.batch)
        )
    print(
        f"Values in, {args.nodes} nodes, batches of {args.batch}, {args.clients} clients, "
        f"{args.seconds:g} s:"
    )
    for backend, r in results.items():
        ratio = r["values_per_s"] / r["floor_per_s"]
        print(f"  {backend}:")
        print(
            f"    POST /values        {r['values_per_s']:10,.0f} values/s   "
            f"p50 {r['p50_ms']:.1f} ms, p99 {r['p99_ms']:.1f} ms (acceptance to readable)"
            + (f", {r['errors']:.0f} errors" if r["errors"] else "")
        )
        if "mqtt_values_per_s" in r:
            print(f"    MQTT reports        {r['mqtt_values_per_s']:10,.0f} values/s")
        elif args.no_mqtt:
            print("    MQTT reports        (the bridge was off: --no-mqtt)")
        else:
            print("    MQTT reports        (no broker on 127.0.0.1:1883)")
        print(
            f"    values.ingest       {r['alone_values_per_s']:10,.0f} values/s   "
            f"p50 {r['alone_p50_ms']:.1f} ms, p99 {r['alone_p99_ms']:.1f} ms "
            "(one writer in process, a batch's transaction)"
        )
        floor = "psycopg COPY" if backend == "postgresql" else "sqlite3 executemany"
        print(f"    floor ({floor:19}) {r['floor_per_s']:10,.0f} values/s")
        print(f"    ratio {ratio:.2f} of the floor")


if __name__ == "__main__":
    main()
