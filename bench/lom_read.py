"""GET /api/v1/nodes/{id}/lom for random nodes of a 100,000-node SQLite database.

Both servers run under uvicorn with one worker; the load (32 connections) is
wrk's when it is installed (``apt-get install wrk``), else a small asyncio
client.  Peer, measured in the same run: bare Starlette serving the same
bytes from memory (bench/_bare.py).  Targets (issue 2): at least 0.5 of the
peer's rate, p99 under 20 ms.

    python bench/lom_read.py [--nodes 100000] [--seconds 15] [--connections 32]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import random
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from bench import _smoke as smoke  # noqa: E402
from bench._servers import start  # noqa: E402
from bench._site import OUT, node_id, site_file  # noqa: E402

BIN = Path(sys.executable).parent
LUA = """
math.randomseed(7)
local n = tonumber(os.getenv("BENCH_NODES"))
request = function()
  return wrk.format("GET", string.format("/api/v1/nodes/n%06d/lom", math.random(0, n - 1)))
end
"""


def database(nodes: int) -> Path:
    db = OUT / f"import-{nodes}.db"
    if not db.exists():
        env = {**os.environ, "LOM_DATABASE_URL": f"sqlite:///{db}"}
        subprocess.run([str(BIN / "lom"), "db", "upgrade"], env=env, check=True)
        subprocess.run([str(BIN / "lom"), "import", str(site_file(nodes))], env=env, check=True)
    return db


def wrk(base: str, nodes: int, seconds: int, connections: int) -> tuple[float, float, float]:
    with tempfile.NamedTemporaryFile("w", suffix=".lua", delete=False) as script:
        script.write(LUA)
    out = subprocess.run(
        ["wrk", "-t1", f"-c{connections}", f"-d{seconds}s", "--latency", "-s", script.name, base],
        env={**os.environ, "BENCH_NODES": str(nodes)},
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    os.unlink(script.name)
    rate = float(re.search(r"Requests/sec:\s+([\d.]+)", out).group(1))  # type: ignore[union-attr]

    def pct(p: str) -> float:
        value, unit = re.search(rf"\s{p}%\s+([\d.]+)(us|ms|s)", out).groups()  # type: ignore[union-attr]
        return float(value) * {"us": 1e-3, "ms": 1.0, "s": 1e3}[unit]

    if re.search(r"Non-2xx", out):
        raise SystemExit(f"errors during the run:\n{out}")
    return rate, pct("50"), pct("99")


async def _client(host: str, port: int, nodes: int, until: float, latencies: list[float]) -> None:
    reader, writer = await asyncio.open_connection(host, port)
    rng = random.Random()
    while time.perf_counter() < until:
        path = f"/api/v1/nodes/{node_id(rng.randrange(nodes))}/lom"
        start = time.perf_counter()
        writer.write(f"GET {path} HTTP/1.1\r\nHost: bench\r\n\r\n".encode())
        head = await reader.readuntil(b"\r\n\r\n")
        length = int(re.search(rb"content-length: (\d+)", head, re.I).group(1))  # type: ignore[union-attr]
        await reader.readexactly(length)
        latencies.append((time.perf_counter() - start) * 1e3)
    writer.close()


def asyncio_load(
    base: str, nodes: int, seconds: int, connections: int
) -> tuple[float, float, float]:
    host, port = base.removeprefix("http://").split(":")
    latencies: list[float] = []

    async def run() -> None:
        until = time.perf_counter() + seconds
        await asyncio.gather(
            *(_client(host, int(port), nodes, until, latencies) for _ in range(connections))
        )

    asyncio.run(run())
    latencies.sort()
    return (
        len(latencies) / seconds,
        latencies[len(latencies) // 2],
        latencies[int(len(latencies) * 0.99)],
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--nodes", type=int, default=100_000)
    parser.add_argument("--seconds", type=int, default=15)
    parser.add_argument("--connections", type=int, default=32)
    args = smoke.parse(parser, nodes=300, seconds=1, connections=4)
    db = database(args.nodes)
    load = wrk if shutil.which("wrk") else asyncio_load
    results = {}
    for name, target, env in (
        (
            "lom server",
            ["api.main:create_app", "--factory"],
            {"LOM_DATABASE_URL": f"sqlite:///{db}"},
        ),
        ("bare Starlette", ["bench._bare:app"], {"BENCH_DB": str(db)}),
    ):
        proc, base = start(target, env, f"/api/v1/nodes/{node_id(0)}/lom")
        try:
            load(base, args.nodes, 2, args.connections)  # warm up
            results[name] = load(base, args.nodes, args.seconds, args.connections)
        finally:
            proc.terminate()
            proc.wait(timeout=10)
    print(
        f"GET /nodes/{{id}}/lom, {args.nodes:,} nodes (SQLite), {args.connections} connections, "
        f"{args.seconds} s, load by {'wrk' if load is wrk else 'asyncio client'}"
    )
    for name, (rate, p50, p99) in results.items():
        print(f"  {name:15s} {rate:9.0f} req/s   p50 {p50:6.2f} ms   p99 {p99:6.2f} ms")
    ours, peer = results["lom server"], results["bare Starlette"]
    ratio = ours[0] / peer[0]
    verdict = "PASS" if ratio >= 0.5 and ours[2] < 20 else "MISS"
    print(
        f"  ratio lom/bare: {ratio:.2f} (target >= 0.5), p99 {ours[2]:.2f} ms (target < 20)"
        f"   [{verdict}]"
    )


if __name__ == "__main__":
    main()
