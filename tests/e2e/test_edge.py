"""The edge of a real server: slow, idle and oversized connections, proxy headers, and a
rate shared by every process on one PostgreSQL database.

Timings are ratios against the same server measured idle in the same test, with wide
margins: the machine is shared."""

from __future__ import annotations

import json
import socket
import statistics
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager, suppress

import httpx
import pytest

from tests.conftest import fresh_database_url
from tests.e2e.conftest import Served, serving

pytestmark = pytest.mark.e2e
HEAD = b"GET /api/v1/health HTTP/1.1\r\nHost: lom.test\r\n"


@pytest.fixture(scope="module")
def database(tmp_path_factory) -> Iterator[str]:
    with fresh_database_url("sqlite", tmp_path_factory.mktemp("edge")) as url:
        yield url


@pytest.fixture(scope="module")
def edge(database) -> Iterator[Served]:
    """A server with a short header timeout and the default head bounds (64 KiB, 100)."""
    with serving(database, LOM_HEADER_TIMEOUT_S="2") as base:
        yield base


def _address(base: Served) -> tuple[str, int]:
    host, port = base.removeprefix("http://").split(":")
    return host, int(port)


def _health_ms(base: Served, n: int = 15) -> float:
    """The median time of ``n`` /health answers on fresh connections, in ms."""
    times = []
    for _ in range(n):
        started = time.perf_counter()
        assert httpx.get(f"{base}/api/v1/health", timeout=30).status_code == 200
        times.append((time.perf_counter() - started) * 1e3)
    return statistics.median(times)


def _closed(sock: socket.socket, within_s: float) -> bytes | None:
    """What the server sent before closing ``sock`` within ``within_s``; None if still open."""
    sock.settimeout(within_s)
    got = b""
    try:
        while chunk := sock.recv(65536):
            got += chunk
    except TimeoutError:
        return None
    except ConnectionResetError:
        pass
    return got


@contextmanager
def _sockets(base: Served, n: int) -> Iterator[list[socket.socket]]:
    with ExitStack() as stack:
        opened = []
        for _ in range(n):
            sock = stack.enter_context(socket.create_connection(_address(base), timeout=10))
            opened.append(sock)
        yield opened


def test_slowloris_sockets_are_closed_after_the_header_timeout(edge):
    base = edge
    idle = _health_ms(base)
    with _sockets(base, 100) as slow:
        started = time.monotonic()
        for sock in slow:
            sock.sendall(HEAD)
        busy = []
        for round_ in range(4):  # a header line each half second: never a whole head
            for sock in slow:
                with suppress(OSError):
                    sock.sendall(b"X-Slow-%d: y\r\n" % round_)
            busy.append(_health_ms(base, 3))
            time.sleep(0.5 if round_ else 0)
        answers = [_closed(sock, 10) for sock in slow]
        elapsed = time.monotonic() - started
    assert all(a is not None for a in answers), "a slow socket was kept open"
    assert all(a.startswith(b"HTTP/1.1 408") for a in answers if a), answers[:3]
    assert elapsed < 30
    assert statistics.median(busy) < max(20 * idle, idle + 200), (idle, busy)


def test_a_silent_socket_is_closed_after_the_header_timeout(edge):
    with _sockets(edge, 1) as (quiet,):
        assert _closed(quiet, 10) == b""  # nothing came: closed without an answer


def test_many_idle_sockets_do_not_keep_a_new_client_out(database):
    with serving(database, LOM_MAX_CONNECTIONS="100", LOM_HEADER_TIMEOUT_S="60") as base:
        idle = _health_ms(base)
        with _sockets(base, 1500) as idlers:
            time.sleep(0.5)
            busy = _health_ms(base, 10)  # each a new connection past the cap
            # the idlest went to make room; the server holds no more than its cap
            closed = sum(1 for sock in idlers if _closed(sock, 0.01) is not None)
            assert closed >= 1500 - 100
        assert busy < max(20 * idle, idle + 200), (idle, busy)


@pytest.mark.parametrize(
    "head",
    [
        HEAD + b"X-Big: " + b"a" * (200 * 1024) + b"\r\n\r\n",
        HEAD + b"".join(b"X-H%d: v\r\n" % i for i in range(500)) + b"\r\n",
    ],
    ids=["a-long-header-line", "too-many-headers"],
)
def test_an_oversized_head_is_431_and_the_server_keeps_answering(edge, head):
    base = edge
    for _ in range(20):
        with _sockets(base, 1) as (sock,):
            with suppress(OSError):  # closed while still sending: refused all the same
                sock.sendall(head)
            answer = _closed(sock, 10)
        assert answer is not None
        assert answer == b"" or answer.startswith(b"HTTP/1.1 431"), answer[:80]
    assert httpx.get(f"{base}/api/v1/health").status_code == 200


def test_a_head_within_the_bounds_is_served(edge):
    base = edge
    headers = {f"x-h{i}": "v" * 100 for i in range(80)}
    assert httpx.get(f"{base}/api/v1/health", headers=headers).status_code == 200


def _logged_clients(base: Served) -> list[str | None]:
    lines = [json.loads(line) for line in base.output.read_text().splitlines() if line]
    return [line["client"] for line in lines if line.get("path") == "/api/v1/health"]


def test_a_rotating_forwarded_for_neither_dodges_the_rate_nor_forges_the_client(database):
    env = {  # one token in 20 s: however slow the machine, none refills during the ten
        "LOM_ANONYMOUS_RATE_PER_S": "0.05",
        "LOM_ANONYMOUS_RATE_BURST": "3",
        "LOM_ACCESS_LOG": "true",
    }
    with serving(database, **env) as base:
        codes = [
            httpx.get(
                f"{base}/api/v1/health", headers={"X-Forwarded-For": f"203.0.113.{i}"}
            ).status_code
            for i in range(10)
        ]
        # at most the burst (the start-up's health checks may have spent some of it)
        assert codes.count(200) <= 3, codes
        assert codes.count(429) >= 7, codes
        time.sleep(0.5)  # the log lines are written after the answers
        assert _logged_clients(base)[-10:] == ["127.0.0.1"] * 10


def test_a_trusted_proxy_forwards_the_client_address(database):
    env = {
        "LOM_ANONYMOUS_RATE_PER_S": "0.5",
        "LOM_ANONYMOUS_RATE_BURST": "3",
        "LOM_ACCESS_LOG": "true",
        "LOM_FORWARDED_ALLOW_IPS": '["127.0.0.1"]',
    }
    with serving(database, **env) as base:
        codes = [
            httpx.get(
                f"{base}/api/v1/health", headers={"X-Forwarded-For": f"203.0.113.{i}"}
            ).status_code
            for i in range(10)
        ]
        assert codes == [200] * 10  # ten clients behind the proxy, a bucket each
        time.sleep(0.5)
        # the last ten lines are ours (the start-up's health checks came before)
        assert _logged_clients(base)[-10:] == [f"203.0.113.{i}" for i in range(10)]


def _hammer(bases: list[Served], token: str, seconds: float) -> int:
    """Requests admitted (200) in ``seconds`` of asking ``bases`` in turn with ``token``."""
    admitted = 0
    clients = [
        httpx.Client(base_url=b, headers={"Authorization": f"Bearer {token}"}) for b in bases
    ]
    deadline = time.monotonic() + seconds
    try:
        i = 0
        while time.monotonic() < deadline:
            if clients[i % len(clients)].get("/api/v1/health").status_code == 200:
                admitted += 1
            i += 1
    finally:
        for client in clients:
            client.close()
    return admitted


def test_two_processes_on_postgresql_share_one_rate(tmp_path):
    rate, burst, seconds = 10, 10, 4.0
    env = {"LOM_RATE_PER_S": str(rate), "LOM_RATE_BURST": str(burst)}
    with (
        fresh_database_url("postgresql", tmp_path) as url,
        serving(url, **env) as one,
        serving(url, **env) as two,
    ):
        started = time.monotonic()
        admitted = _hammer([one, two], one.token, seconds)
        elapsed = time.monotonic() - started
    allowed = burst + rate * elapsed
    # one process's rate, give or take a share each; per process it would be twice that
    assert admitted <= allowed * 1.3 + 4, (admitted, allowed)
    assert admitted >= allowed * 0.5, (admitted, allowed)


def test_past_the_request_cap_a_new_request_is_503_until_one_ends(database):
    with serving(database, LOM_MAX_CONCURRENCY="16") as base:
        held = (
            b"POST /api/v1/nodes HTTP/1.1\r\nHost: lom.test\r\n"
            b"Authorization: Bearer " + base.token.encode() + b"\r\n"
            b"Content-Type: application/json\r\nContent-Length: 100\r\n\r\n{"
        )  # a body that never comes: each request stays in hand
        with _sockets(base, 16) as slow:
            for sock in slow:
                sock.sendall(held)
            time.sleep(1.0)
            assert httpx.get(f"{base}/api/v1/health", timeout=30).status_code == 503
        deadline = time.monotonic() + 30
        while httpx.get(f"{base}/api/v1/health", timeout=30).status_code != 200:
            assert time.monotonic() < deadline, "the cap was not given back"
            time.sleep(0.2)
