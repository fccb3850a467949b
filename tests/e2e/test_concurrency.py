"""Sixteen writers at once against a real server: If-Match loses nothing, readers see whole LOMs.

Each writer reads a counter off the node and writes it back one higher
with that ETag; a 412 means someone else got there first and it reads
again.  A lost update would leave the counter short of the number of
successes.  Every write sets two fields from the one count, so a reader
that ever saw them disagree would have seen half a write.  The same race
runs on a tus upload's offset.
"""

from __future__ import annotations

import base64
import threading
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest

pytestmark = pytest.mark.e2e
WRITERS = 16
ATTEMPTS = 12
"""Attempts per writer: a bounded run, whatever the machine's speed."""
READERS = 3
CHUNK = 16


def test_sixteen_writers_with_if_match_lose_no_update(server):
    api = f"{server}/api/v1"
    node = "lab-office"
    with httpx.Client(base_url=api, headers=server.headers) as c:
        before = c.get(f"/nodes/{node}").json()
    start, untouched = before["revision"], (before["name"], before["location"]["x"])
    done = threading.Event()
    won: list[tuple[int, int]] = []  # (count written, revision it made)
    torn: list[str] = []

    def write(worker: int) -> list[int]:
        statuses = []
        with httpx.Client(base_url=api, headers=server.headers, timeout=60) as c:
            for _ in range(ATTEMPTS):
                seen = c.get(f"/nodes/{node}")
                assert seen.status_code == 200, seen.text
                count = int(seen.json()["location"]["x"]) + 1
                answer = c.patch(
                    f"/nodes/{node}",
                    json={"name": f"count {count}", "location": {"x": float(count)}},
                    headers={"If-Match": seen.headers["etag"], "content-type": "application/json"},
                )
                statuses.append(answer.status_code)
                if answer.status_code == 200:
                    won.append((count, answer.json()["revision"]))
        return statuses

    def read() -> int:
        last, reads = 0, 0
        with httpx.Client(base_url=api, timeout=60) as c:
            while not done.is_set():
                doc = c.get(f"/nodes/{node}").json()
                reads += 1
                pair = (doc["name"], doc["location"]["x"])
                if pair != untouched and pair[0] != f"count {int(pair[1])}":
                    torn.append(f"name {pair[0]!r} beside x {pair[1]}")
                if doc["revision"] < last:
                    torn.append(f"revision went back from {last} to {doc['revision']}")
                last = doc["revision"]
        return reads

    with ThreadPoolExecutor(WRITERS + READERS) as pool:
        readers = [pool.submit(read) for _ in range(READERS)]
        try:
            statuses = [s for batch in pool.map(write, range(WRITERS)) for s in batch]
        finally:  # a writer that failed must not leave the readers reading for ever
            done.set()
        reads = sum(r.result() for r in readers)

    assert set(statuses) <= {200, 412}, sorted(set(statuses))
    assert torn == []
    assert reads > 0
    successes = statuses.count(200)
    assert successes == len(won) > 0
    # every success made its own revision, and they run on from the start with no gap
    assert sorted(r for _, r in won) == list(range(start + 1, start + successes + 1))
    with httpx.Client(base_url=api, headers=server.headers) as c:
        final = c.get(f"/nodes/{node}").json()
        history = c.get(f"/nodes/{node}/history", params={"limit": 1000})
    assert final["revision"] == start + successes
    assert final["location"]["x"] == untouched[1] + successes  # no increment lost
    changes = {h["revision"]: h["change"] for h in history.json()["items"]}
    for count, revision in won:  # each success is in the history as it was sent
        assert changes[revision]["name"] == f"count {count}"


def test_sixteen_appenders_race_for_one_tus_offset(server):
    api = f"{server}/api/v1"
    tus = {**server.headers, "Tus-Resumable": "1.0.0"}
    length = WRITERS * 4 * CHUNK
    name = base64.b64encode(b"race.bin").decode()
    created = httpx.post(
        f"{api}/nodes/lab-store/uploads",
        headers={**tus, "Upload-Length": str(length), "Upload-Metadata": f"filename {name}"},
    )
    assert created.status_code == 201, created.text
    url = f"{server}{created.headers['location']}"
    index = created.headers["lom-file-index"]

    def append(worker: int) -> list[int]:
        statuses = []
        letter = bytes([ord("a") + worker]) * CHUNK
        with httpx.Client(headers=tus, timeout=60) as c:
            while True:
                offset = int(c.head(url).headers["upload-offset"])
                if offset >= length:
                    return statuses
                answer = c.patch(
                    url,
                    content=letter,
                    headers={
                        "Upload-Offset": str(offset),
                        "content-type": "application/offset+octet-stream",
                    },
                )
                statuses.append(answer.status_code)
                assert answer.status_code in (204, 409), answer.text

    with ThreadPoolExecutor(WRITERS) as pool:
        statuses = [s for batch in pool.map(append, range(WRITERS)) for s in batch]
    assert statuses.count(204) == length // CHUNK  # each chunk stored once, none twice
    stored = httpx.get(f"{api}/nodes/lab-store/files/{index}").content
    assert len(stored) == length
    blocks = [stored[i : i + CHUNK] for i in range(0, length, CHUNK)]
    assert all(len(set(b)) == 1 for b in blocks)  # whole chunks, never interleaved
