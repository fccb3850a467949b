"""ELMA's posed scene (GET /robots/elma/scene.glb) while its legs move at 25 Hz.

Ours packs the meshes once and writes only the node transforms per request.
Peer, measured in the same run against the same database and poses: a
Starlette app that builds the same trimesh Scene (the same meshes, loaded
once) with the legs' current transforms and calls its ``export`` for every
request.  Both run under uvicorn with one worker and are loaded by wrk
(8 connections) without If-None-Match, so every request renders.  A writer
moves one leg every 40 ms (25 pose changes a second) through
storage.values.ingest, as the simulation's frames do.  The latency is a
viewer's: one client polling at 25 Hz with If-None-Match while the legs
move, as the viewer does.  Targets (issue 4): at least 5 times the peer's
rate, p99 under 10 ms.

    python bench/mesh.py [--seconds 20] [--still]
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from bench import _smoke as smoke  # noqa: E402
from bench._servers import start  # noqa: E402
from bench._site import OUT  # noqa: E402

BIN = Path(sys.executable).parent
PEER_APP = """
import io
import orjson
import trimesh
from starlette.applications import Starlette
from starlette.responses import Response
from starlette.routing import Route

from sim_bridge import posing
from storage import files, nodes
from storage.files.blobs import BlobStore
from storage.config import get_settings
from storage.db import Database
from models3d import kinematics

database = Database.open(get_settings())
blobs = BlobStore.from_settings(get_settings())
meshes = {}


def mesh_for(session, part):
    stored = files.get(session, part.mesh.node, part.mesh.index)
    if stored.info.sha256 not in meshes:
        data = b"".join(files.read(session, blobs, stored, 0, stored.size))
        meshes[stored.info.sha256] = posing.flatten(
            trimesh.load(io.BytesIO(data), file_type="glb", process=False)
        )
    return stored.info.sha256, meshes[stored.info.sha256]


def render(site):
    with database.read() as session:
        parts = [posing.part_of(m) for m in nodes.site_documents(session, site)]
        ids = {p.id for p in parts}
        scene = trimesh.Scene()
        for p in parts:
            local = p.frame @ kinematics.joint_matrix(p.joints, p.current)
            parent = p.parent if p.parent in ids else scene.graph.base_frame
            if p.mesh is None:
                scene.graph.update(frame_to=p.id, frame_from=parent, matrix=local)
                continue
            name, mesh = mesh_for(session, p)
            scene.add_geometry(
                mesh, geom_name=name, node_name=p.id, parent_node_name=parent, transform=local
            )
        return scene.export(file_type="glb")


async def serve(request):
    from starlette.concurrency import run_in_threadpool

    data = await run_in_threadpool(render, request.path_params["site"])
    return Response(data, media_type="model/gltf-binary")


app = Starlette(routes=[Route("/robots/{site}/scene.glb", serve)])
"""


def prepare(db: Path) -> None:
    env = {**os.environ, "LOM_DATABASE_URL": f"sqlite:///{db}"}
    fresh = not db.exists()
    subprocess.run([str(BIN / "lom"), "db", "upgrade"], env=env, check=True, capture_output=True)
    if fresh:
        subprocess.run([str(BIN / "lom"), "seed", "elma"], env=env, check=True, capture_output=True)


def wrk(url: str, seconds: int) -> tuple[float, float]:
    out = subprocess.run(
        ["wrk", "-t1", "-c8", f"-d{seconds}s", "--latency", url],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    if "Non-2xx" in out:
        raise SystemExit(f"wrk saw failed requests:\n{out}")
    rate = float(re.search(r"Requests/sec:\s+([\d.]+)", out).group(1))  # type: ignore[union-attr]
    value, unit = re.search(r"99%\s+([\d.]+)(\w+)", out).groups()  # type: ignore[union-attr]
    p99 = float(value) * {"us": 0.001, "ms": 1.0, "s": 1000.0}[unit]
    return rate, p99


def viewer(url: str, seconds: int) -> tuple[float, float, int, int]:
    """Poll at 25 Hz with If-None-Match: p50 and p99 in ms, renders and 304s."""
    import httpx

    latencies, renders, unchanged, tag = [], 0, 0, None
    with httpx.Client(timeout=10) as client:
        next_at = time.monotonic()
        end = next_at + seconds
        while next_at < end:
            headers = {"If-None-Match": tag} if tag else {}
            start = time.perf_counter()
            response = client.get(url, headers=headers)
            latencies.append((time.perf_counter() - start) * 1000)
            if response.status_code == 200:
                renders, tag = renders + 1, response.headers.get("etag")
            elif response.status_code == 304:
                unchanged += 1
            else:
                raise SystemExit(f"viewer got {response.status_code}: {response.text}")
            next_at += 0.04
            time.sleep(max(0.0, next_at - time.monotonic()))
    latencies.sort()
    return (
        latencies[len(latencies) // 2],
        latencies[int(len(latencies) * 0.99)],
        renders,
        unchanged,
    )


class Walker:
    """Moves one leg every 40 ms through the storage layer, round the six, in a process of its
    own: a thread here would hold the GIL against the viewer's client and slow its clock."""

    def __init__(self, db: Path) -> None:
        self.db = db
        self.stop = multiprocessing.Event()
        self.moves = multiprocessing.Value("i", 0)
        self.process = multiprocessing.Process(
            target=_walk, args=(str(db), self.stop, self.moves), daemon=True
        )

    def start(self) -> None:
        self.process.start()

    def is_alive(self) -> bool:
        return self.process.is_alive()

    def join(self) -> None:
        self.process.join(timeout=10)


def _walk(db: str, stop: Any, moves: Any) -> None:
    from datetime import timedelta

    from lom.access import SYSTEM
    from models3d import elma_body
    from storage import values
    from storage.config import Settings
    from storage.db import Database
    from storage.types import utcnow

    database = Database.open(Settings(database_url=f"sqlite:///{db}"))
    tick = 0
    next_at = time.monotonic()
    while not stop.is_set():
        leg = elma_body.LEGS[tick % 6]
        phase = tick * 0.04 * 2 * math.pi / 2.4
        node = f"elma-leg-{leg}"
        with database.write() as session:
            values.ingest(
                session,
                [
                    values.Value(node, "nvoAlphaPos", 30 * math.sin(phase)),
                    values.Value(node, "nvoBetaPos", 20 * math.cos(phase)),
                ],
                actor=SYSTEM,
                may_set=values.BOTH,
                source="sim",
                now=utcnow(),
                max_future=timedelta(0),
            )
        with moves.get_lock():
            moves.value += 1
        tick += 1
        next_at += 0.04
        stop.wait(max(0.0, next_at - time.monotonic()))
    database.dispose()


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=int, default=20)  # 500 polls: a p99 of 5 samples
    parser.add_argument("--still", action="store_true", help="no leg moves (for comparison)")
    args = smoke.parse(parser, seconds=1)
    if shutil.which("wrk") is None:
        raise SystemExit("bench/mesh.py needs wrk (apt-get install wrk; make bench does)")
    OUT.mkdir(parents=True, exist_ok=True)
    db = OUT / "mesh.db"
    prepare(db)
    env = {"LOM_DATABASE_URL": f"sqlite:///{db}"}
    (OUT / "bench_trimesh_scene.py").write_text(PEER_APP)
    # each is probed at the scene, so both have loaded their meshes before they are timed
    ours, ours_base = start(
        ["api.main:create_app", "--factory"], env, "/api/v1/robots/elma/scene.glb"
    )
    peer, peer_base = start(
        ["--app-dir", str(OUT), "bench_trimesh_scene:app"], env, "/robots/elma/scene.glb"
    )
    walker = Walker(db)
    if not args.still:
        walker.start()
    try:
        time.sleep(0.5)
        ours_rate, ours_p99 = wrk(f"{ours_base}/api/v1/robots/elma/scene.glb", args.seconds)
        peer_rate, peer_p99 = wrk(f"{peer_base}/robots/elma/scene.glb", args.seconds)
        p50, p99, renders, unchanged = viewer(
            f"{ours_base}/api/v1/robots/elma/scene.glb", args.seconds
        )
        # the machine's floor: the cheapest read there is, polled the same way
        floor50, floor99, _, _ = viewer(f"{ours_base}/api/v1/nodes/elma-head", args.seconds)
    finally:
        walker.stop.set()
        if walker.is_alive():
            walker.join()
        for proc in (ours, peer):
            proc.terminate()
            proc.wait(timeout=10)
    moves = walker.moves.value / (4 * args.seconds + 0.5)
    ratio = ours_rate / peer_rate
    print(f"GET /robots/elma/scene.glb, legs moving {moves:.0f} times/s")
    print("  wrk -c8, every request rendered:")
    print(f"    lom (packed template)      {ours_rate:8.0f} req/s   p99 {ours_p99:6.2f} ms")
    print(f"    trimesh Scene + export     {peer_rate:8.0f} req/s   p99 {peer_p99:6.2f} ms")
    print(
        f"  a viewer polling at 25 Hz with If-None-Match: p50 {p50:.2f} ms, p99 {p99:.2f} ms "
        f"({renders} renders, {unchanged} not modified)"
    )
    print(
        f"  the same viewer polling GET /nodes/elma-head (the floor here): "
        f"p50 {floor50:.2f} ms, p99 {floor99:.2f} ms"
    )
    verdict = "ok" if ratio >= 5 and p99 < 10 else "MISS"
    print(f"  ratio {ratio:.1f} (target >= 5), viewer p99 {p99:.2f} ms (target < 10)   [{verdict}]")


if __name__ == "__main__":
    main()
