"""The mixed load of bench/load.py, for locust: each user as fast as it can, no think time.

Weights: LOM reads 50, value batches (``BENCH_BATCH`` rooms' temperatures reported in
one ``POST /values``, a fifth of the mix) 24, slice reads (with a window's
acknowledgement every 16) 20, routes 10, merge patches with If-Match on a small hot set
of nodes 10 (a 412 is the race lost, as intended), a running simulation's state 5.  A 429
(a token over its rate) is intended too.  Both are recorded under their own names, so the
report keeps them apart from errors.
"""

from __future__ import annotations

import itertools
import json
import os
import random
from collections.abc import Callable
from typing import Any

from locust import FastHttpUser, constant, task

TOKENS = os.environ["BENCH_TOKENS"].split(",")
NODES = int(os.environ["BENCH_NODES"])
HOT = int(os.environ.get("BENCH_HOT", "32"))
RUN = os.environ.get("BENCH_RUN", "")
FILE = os.environ.get("BENCH_FILE", "")  # /api/v1/nodes/{id}/files/{index}
READS_ONLY = os.environ.get("BENCH_READS_ONLY") == "1"
BATCH = int(os.environ.get("BENCH_BATCH", "50"))
WINDOW = 16
INTENDED = {412, 429}
_users = itertools.count()


def _all_applied(answer: Any) -> str | None:
    refused = answer.json()["refused"]
    return f"items refused: {refused[:1]}" if refused else None


def node(i: int) -> str:
    return f"n{i:06d}"


class Mixed(FastHttpUser):
    wait_time = constant(0)

    def on_start(self) -> None:
        number = next(_users)
        self.rng = random.Random(number)
        self.auth = {"Authorization": f"Bearer {TOKENS[number % len(TOKENS)]}"}
        self.session: str | None = None
        self.slice = 0

    def _call(
        self,
        method: str,
        path: str,
        name: str,
        headers: dict[str, str] | None = None,
        check: Callable[[Any], str | None] | None = None,
        **kwargs: object,
    ) -> object:
        """``check``: what is wrong with a success's answer, if anything (a failure then)."""
        headers = {**self.auth, **(headers or {})}
        with self.client.request(
            method, path, name=name, catch_response=True, headers=headers, **kwargs
        ) as r:
            if r.status_code in INTENDED:
                r.request_meta["name"] = f"{name} -> {r.status_code}"
                r.success()
            elif r.status_code >= 400 or r.status_code == 0:
                r.failure(f"{r.status_code}: {(r.text or '')[:200]}")
            elif check is not None and (wrong := check(r)) is not None:
                r.failure(wrong)
            return r

    @task(50)
    def lom(self) -> None:
        self._call("GET", f"/api/v1/nodes/{node(self.rng.randrange(NODES))}/lom", "GET lom")

    @task(24)
    def values(self) -> None:
        if READS_ONLY:
            return self.lom()
        batch = [
            {
                "node": node(self.rng.randrange(NODES)),
                "nv": "nvoTemp",
                "value": round(self.rng.uniform(18, 24), 2),
            }
            for _ in range(BATCH)
        ]
        self._call("POST", "/api/v1/values", "POST values", json=batch, check=_all_applied)
        return None

    @task(20)
    def slices(self) -> None:
        if READS_ONLY or not FILE:
            return self.lom()
        if self.session is None:
            opened = self._call(
                "POST",
                f"{FILE}/sessions",
                "POST session",
                json={"request": "open_to_send", "window": WINDOW, "receive_timeout_ms": 60000},
            )
            if opened.status_code != 201:  # type: ignore[attr-defined]
                return None
            self.session, self.slice = opened.headers["location"], 0  # type: ignore[attr-defined]
        got = self._call("GET", f"{self.session}/slices/{self.slice}", "GET slice")
        self.slice += 1
        if got.headers.get("slice-final") == "?1":  # type: ignore[attr-defined]
            self._call("DELETE", self.session, "DELETE session")
            self.session = None
        elif self.slice % WINDOW == 0:
            body = {"window": self.slice // WINDOW - 1, "next_packet": WINDOW}
            self._call("POST", f"{self.session}/ack", "POST ack", json=body)
        return None

    @task(10)
    def route(self) -> None:
        if READS_ONLY:
            return self.lom()
        a, b = self.rng.randrange(NODES), self.rng.randrange(NODES)
        self._call("GET", f"/api/v1/routes?from={node(a)}&to={node(b)}", "GET route")
        return None

    @task(10)
    def patch(self) -> None:
        if READS_ONLY:
            return self.lom()
        target = f"/api/v1/nodes/{node(self.rng.randrange(HOT))}"
        seen = self._call("GET", target, "GET node (for If-Match)")
        if seen.status_code != 200:  # type: ignore[attr-defined]
            return None
        patch = {"location": {"x": self.rng.uniform(0, 100)}}
        self._call(
            "PATCH",
            target,
            "PATCH If-Match",
            data=json.dumps(patch),
            headers={
                "If-Match": seen.headers["etag"],  # type: ignore[attr-defined]
                "Content-Type": "application/merge-patch+json",
            },
        )
        return None

    @task(5)
    def sim(self) -> None:
        if READS_ONLY or not RUN:
            return self.lom()
        self._call("GET", f"/api/v1/sims/{RUN}", "GET sim")
        return None
