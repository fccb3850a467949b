"""Node file transfer, against Starlette's FileResponse serving the same bytes from disk.

1. Range GETs of 64 KiB at random offsets of a 5 MiB file (wrk, 8 connections):
   MiB/s, target at least 0.8 of FileResponse's.
2. 32-byte slices: LonMark-style sessions (8 clients, each reading its own
   session window by window) against FileResponse answering 32-byte Range
   requests (8 clients), the same asyncio client for both: target 3 times.
3. Server memory while 8 clients download a 200 MiB file: target under 64 MiB
   above idle.

    python bench/transfer.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from bench._servers import start  # noqa: E402
from bench._site import OUT  # noqa: E402

BIN = Path(sys.executable).parent
SMALL = 5 * 2**20
LARGE = 200 * 2**20
LUA = """
math.randomseed(11)
local size = tonumber(os.getenv("BENCH_SIZE"))
request = function()
  local start = math.random(0, size - 65536)
  local range = "bytes=" .. start .. "-" .. (start + 65535)
  return wrk.format("GET", os.getenv("BENCH_PATH"), {Range = range})
end
"""
PEER_APP = """
import os
from starlette.applications import Starlette
from starlette.responses import FileResponse
from starlette.routing import Route
DIR = os.environ["BENCH_DIR"]
async def serve(request):
    return FileResponse(os.path.join(DIR, request.path_params["name"]))
app = Starlette(routes=[Route("/files/{name}", serve)])
"""


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


def prepare(db: Path, files_dir: Path) -> None:
    """A node holding a 5 MiB and a 200 MiB file, and the same bytes on disk for the peer."""
    env = {**os.environ, "LOM_DATABASE_URL": f"sqlite:///{db}"}
    if db.exists():
        return
    subprocess.run([str(BIN / "lom"), "db", "upgrade"], env=env, check=True, capture_output=True)
    code = f"""
import os
from storage.config import Settings
from storage.db import Database, make_engine
from storage.blobs import DatabaseBlobs
from storage import files, nodes
from lom.node import NodeCreate
db = Database(make_engine(Settings(database_url="sqlite:///{db}")))
blobs = DatabaseBlobs(64 * 1024)
with db.write() as s:
    nodes.create_node(s, NodeCreate(id="bench", name="Bench"))
    for index, size in ((2, {SMALL}), (3, {LARGE})):
        data = open(os.path.join("{files_dir}", f"f{{index}}.bin"), "rb").read()
        files.put(s, blobs, "bench", index, name=f"f{{index}}.bin",
                  media_type="application/octet-stream", data=data)
"""
    subprocess.run([sys.executable, "-c", code], env=env, check=True, cwd=ROOT)


def wrk_range(base: str, path: str, seconds: int) -> float:
    with tempfile.NamedTemporaryFile("w", suffix=".lua", delete=False) as script:
        script.write(LUA)
    out = subprocess.run(
        ["wrk", "-t1", "-c8", f"-d{seconds}s", "-s", script.name, base],
        env={**os.environ, "BENCH_SIZE": str(SMALL), "BENCH_PATH": path},
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    os.unlink(script.name)
    value, unit = re.search(r"Transfer/sec:\s+([\d.]+)(\w+)", out).groups()  # type: ignore[union-attr]
    return float(value) * {"KB": 1 / 1024, "MB": 1.0, "GB": 1024.0}[unit]


async def _slices(base: str, seconds: float, clients: int) -> int:
    done = 0

    async def one() -> None:
        nonlocal done
        async with httpx.AsyncClient(base_url=base, timeout=30) as c:
            opened = await c.post(
                "/api/v1/nodes/bench/files/2/sessions",
                json={"request": "open_to_send", "window": 16, "receive_timeout_ms": 60000},
            )
            url = opened.headers["location"]
            n = 0
            until = time.perf_counter() + seconds
            while time.perf_counter() < until:
                await c.get(f"{url}/slices/{n}")
                done += 1
                if (n + 1) % 16 == 0:
                    await c.post(f"{url}/ack", json={"window": n // 16, "next_packet": 16})
                n += 1

    await asyncio.gather(*(one() for _ in range(clients)))
    return done


async def _ranges(base: str, seconds: float, clients: int) -> int:
    done = 0

    async def one() -> None:
        nonlocal done
        async with httpx.AsyncClient(base_url=base, timeout=30) as c:
            n = 0
            until = time.perf_counter() + seconds
            while time.perf_counter() < until:
                start = (n * 32) % (SMALL - 32)
                await c.get("/files/f2.bin", headers={"Range": f"bytes={start}-{start + 31}"})
                done += 1
                n += 1

    await asyncio.gather(*(one() for _ in range(clients)))
    return done


def memory_under_downloads(proc: subprocess.Popen[bytes], url: str) -> float:
    idle = rss_mib(proc.pid)
    peak = idle
    stop = threading.Event()

    def watch() -> None:
        nonlocal peak
        while not stop.is_set():
            peak = max(peak, rss_mib(proc.pid))
            time.sleep(0.05)

    watcher = threading.Thread(target=watch)
    watcher.start()
    downloads = [
        subprocess.Popen(["curl", "-s", "-o", "/dev/null", "--limit-rate", "20M", url])
        for _ in range(8)
    ]
    for d in downloads:
        d.wait()
    stop.set()
    watcher.join()
    return peak - idle


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=int, default=10)
    args = parser.parse_args()
    files_dir = OUT / "transfer-files"
    files_dir.mkdir(parents=True, exist_ok=True)
    for index, size in ((2, SMALL), (3, LARGE)):
        path = files_dir / f"f{index}.bin"
        if not path.exists() or path.stat().st_size != size:
            path.write_bytes(hashlib.shake_256(b"lom").digest(size))
    db = OUT / "transfer.db"
    prepare(db, files_dir)
    env = {"LOM_DATABASE_URL": f"sqlite:///{db}", "LOM_MAX_FILE_BYTES": str(LARGE)}
    peer_module = OUT / "bench_fileresponse.py"
    peer_module.write_text(PEER_APP)
    ours, ours_base = start(["api.main:create_app", "--factory"], env, "/api/v1/health")
    peer, peer_base = start(
        ["--app-dir", str(OUT), "bench_fileresponse:app"],
        {"BENCH_DIR": str(files_dir)},
        "/files/f2.bin",
    )
    try:
        have_wrk = shutil.which("wrk") is not None
        if have_wrk:
            ours_mib = wrk_range(ours_base, "/api/v1/nodes/bench/files/2", args.seconds)
            peer_mib = wrk_range(peer_base, "/files/f2.bin", args.seconds)
        slices = asyncio.run(_slices(ours_base, args.seconds, 8)) / args.seconds
        ranges = asyncio.run(_ranges(peer_base, args.seconds, 8)) / args.seconds
        memory = memory_under_downloads(ours, f"{ours_base}/api/v1/nodes/bench/files/3")
    finally:
        for proc in (ours, peer):
            proc.terminate()
            proc.wait(timeout=10)
    print("node files vs Starlette FileResponse (same bytes on disk), one uvicorn worker each")
    if have_wrk:
        print(
            f"  64 KiB Range GETs, 5 MiB file, wrk -c8: lom {ours_mib:7.1f} MiB/s, "
            f"FileResponse {peer_mib:7.1f} MiB/s, ratio {ours_mib / peer_mib:.2f} (target >= 0.8)"
        )
    else:
        print("  64 KiB Range GETs: skipped (install wrk)")
    print(
        f"  32-byte slices, 8 clients: sessions {slices:7.0f}/s, FileResponse ranges "
        f"{ranges:7.0f}/s, ratio {slices / ranges:.2f} (target >= 3)"
    )
    print(f"  8 clients downloading 200 MiB: server RSS +{memory:.1f} MiB above idle (target < 64)")
    print(
        json.dumps(
            {
                "range_ratio": ours_mib / peer_mib if have_wrk else None,
                "slice_ratio": slices / ranges,
                "memory_mib": memory,
            }
        )
    )


if __name__ == "__main__":
    main()
