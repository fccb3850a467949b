"""Node file transfer, against Starlette's FileResponse serving the same bytes from disk.

1. Range GETs of 64 KiB at random offsets of a 5 MiB file (wrk, 8 connections):
   MiB/s, target at least 0.8 of FileResponse's.
2. 32-byte slices: LonMark-style sessions (8 wrk connections, each reading
   its own session in windows of 16 and acknowledging each) against
   FileResponse answering 32-byte Range requests (8 wrk connections): target
   3 times.  wrk drives both: an asyncio httpx client tops out near 600
   requests/s here, below either server, and would hide the difference.
3. Server memory while 8 clients download a 200 MiB file: target under 64 MiB
   above idle.

    python bench/transfer.py [--seconds 10]
"""

from __future__ import annotations

import argparse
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
from bench import _smoke as smoke  # noqa: E402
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
# each thread knows its number; with one connection per thread, a thread walks its own
# session (or its own offsets) in order
NUMBERED_THREADS = """
local threads = 0
function setup(thread)
  threads = threads + 1
  thread:set("id", threads)
end
"""
SLICES_LUA = """
function init(args)
  local urls = {}
  for u in string.gmatch(os.getenv("BENCH_SESSIONS"), "%S+") do urls[#urls + 1] = u end
  url = urls[id]
  window = tonumber(os.getenv("BENCH_WINDOW"))
  n = 0
  ack = false
end
function request()
  if ack then
    ack = false
    local done = math.floor(n / window) - 1
    local body = string.format('{"window": %d, "next_packet": %d}', done, window)
    return wrk.format("POST", url .. "/ack", {["Content-Type"] = "application/json"}, body)
  end
  local path = url .. "/slices/" .. n
  n = n + 1
  ack = n % window == 0
  return wrk.format("GET", path)
end
"""
RANGES_LUA = """
function init(args)
  n = id * 100000
  size = tonumber(os.getenv("BENCH_SIZE"))
end
function request()
  local start = (n * 32) % (size - 32)
  n = n + 1
  local range = "bytes=" .. start .. "-" .. (start + 31)
  return wrk.format("GET", os.getenv("BENCH_PATH"), {Range = range})
end
"""
WINDOW = 16
CONNECTIONS = 8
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
    fresh = not db.exists()
    # a database kept from an earlier run still gets this checkout's migrations
    subprocess.run([str(BIN / "lom"), "db", "upgrade"], env=env, check=True, capture_output=True)
    if not fresh:
        return
    code = f"""
import os
from storage.config import Settings
from storage.db import Database, make_engine
from storage.files.blobs import DatabaseBlobs
from storage import files, nodes
from lom.node import NodeCreate
from lom.access import SYSTEM
db = Database(make_engine(Settings(database_url="sqlite:///{db}")))
blobs = DatabaseBlobs(64 * 1024)
with db.write() as s:
    nodes.create_node(s, NodeCreate(id="bench", name="Bench"), actor=SYSTEM)
    for index, size in ((2, {SMALL}), (3, {LARGE})):
        data = open(os.path.join("{files_dir}", f"f{{index}}.bin"), "rb").read()
        files.put(s, blobs, "bench", index, name=f"f{{index}}.bin",
                  media_type="application/octet-stream", data=data)
"""
    subprocess.run([sys.executable, "-c", code], env=env, check=True, cwd=ROOT)


def wrk(base: str, lua: str, seconds: int, threads: int, env: dict[str, str]) -> str:
    with tempfile.NamedTemporaryFile("w", suffix=".lua", delete=False) as script:
        script.write(NUMBERED_THREADS + lua)
    out = subprocess.run(
        ["wrk", f"-t{threads}", f"-c{CONNECTIONS}", f"-d{seconds}s", "-s", script.name, base],
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    os.unlink(script.name)
    if "Non-2xx" in out:
        raise SystemExit(f"wrk saw failed requests:\n{out}")
    return out


def wrk_range(base: str, path: str, seconds: int) -> float:
    out = wrk(base, LUA, seconds, 1, {"BENCH_SIZE": str(SMALL), "BENCH_PATH": path})
    value, unit = re.search(r"Transfer/sec:\s+([\d.]+)(\w+)", out).groups()  # type: ignore[union-attr]
    return float(value) * {"KB": 1 / 1024, "MB": 1.0, "GB": 1024.0}[unit]


def _requests_per_second(out: str) -> float:
    return float(re.search(r"Requests/sec:\s+([\d.]+)", out).group(1))  # type: ignore[union-attr]


def session_slices(base: str, seconds: int) -> float:
    """Slices per second (acknowledgements not counted) through 8 sessions at once."""
    sessions = []
    for _ in range(CONNECTIONS):
        opened = httpx.post(
            f"{base}/api/v1/nodes/bench/files/2/sessions",
            json={"request": "open_to_send", "window": WINDOW, "receive_timeout_ms": 60000},
        )
        opened.raise_for_status()
        sessions.append(opened.headers["location"])
    env = {"BENCH_SESSIONS": " ".join(sessions), "BENCH_WINDOW": str(WINDOW)}
    out = wrk(base, SLICES_LUA, seconds, CONNECTIONS, env)
    return _requests_per_second(out) * WINDOW / (WINDOW + 1)


def fileresponse_ranges(base: str, seconds: int) -> float:
    env = {"BENCH_SIZE": str(SMALL), "BENCH_PATH": "/files/f2.bin"}
    return _requests_per_second(wrk(base, RANGES_LUA, seconds, CONNECTIONS, env))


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
    args = smoke.parse(parser, seconds=1)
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
        if shutil.which("wrk") is None:
            raise SystemExit("bench/transfer.py needs wrk (apt-get install wrk; make bench does)")
        ours_mib = wrk_range(ours_base, "/api/v1/nodes/bench/files/2", args.seconds)
        peer_mib = wrk_range(peer_base, "/files/f2.bin", args.seconds)
        slices = session_slices(ours_base, args.seconds)
        ranges = fileresponse_ranges(peer_base, args.seconds)
        memory = memory_under_downloads(ours, f"{ours_base}/api/v1/nodes/bench/files/3")
    finally:
        for proc in (ours, peer):
            proc.terminate()
            proc.wait(timeout=10)
    print("node files vs Starlette FileResponse (same bytes on disk), one uvicorn worker each")
    print(
        f"  64 KiB Range GETs, 5 MiB file, wrk -c8: lom {ours_mib:7.1f} MiB/s, "
        f"FileResponse {peer_mib:7.1f} MiB/s, ratio {ours_mib / peer_mib:.2f} (target >= 0.8)"
    )
    print(
        f"  32-byte slices, wrk -c8: sessions {slices:7.0f}/s (window {WINDOW}, acks apart), "
        f"FileResponse 32-byte ranges {ranges:7.0f}/s, ratio {slices / ranges:.2f} (target >= 3)"
    )
    print(f"  8 clients downloading 200 MiB: server RSS +{memory:.1f} MiB above idle (target < 64)")
    print(
        json.dumps(
            {
                "range_ratio": ours_mib / peer_mib,
                "slice_ratio": slices / ranges,
                "memory_mib": memory,
            }
        )
    )


if __name__ == "__main__":
    main()
