"""ELMA's simulation: how fast it runs, alone and persisting, and what it costs the API.

1. Headless: simulated seconds per wall second of one robot (AFSM, tripod, the
   elma profile, 10 ms ticks) with fieldbus accounting, against the peer: a
   bare six-leg state step in plain Python at the same tick (each servo slewed
   toward a target that flips every half cycle), measured in the same run.
   Target: at least 2,000.
2. Persisting: the same robot run by the server's bridge at speed max, writing
   its values and poses to SQLite 25 times a wall second.  Target: at least 20.
3. A fleet: 20 robots (``lom seed elma --robots 20``) at real time, each
   persisting at 25 Hz, in one uvicorn worker, while readers at a steady pace
   (four clients, 50 requests a second each) read ``GET /api/v1/nodes/{id}/lom``.
   Target: the read p99 within twice its idle value, and the runs at real time.
   The same read under wrk's saturating load is printed too: there the fleet's
   frames compete with a core already full of reads.

    python bench/sim.py [--seconds 10] [--robots 20]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from bench import _smoke as smoke  # noqa: E402
from bench._servers import admin_token, start  # noqa: E402
from bench._site import OUT  # noqa: E402
from bench.mesh import wrk  # noqa: E402

BIN = Path(sys.executable).parent
TICK_S = 0.01


def bare(seconds: float) -> float:
    """The peer: six legs' two servos slewing at 60 deg/s, targets flipping each 1.45 s."""
    position = [0.0] * 12
    target = [15.0 if i % 2 == 0 else 20.0 for i in range(12)]
    most = 60.0 * TICK_S
    flip = round(1.45 / TICK_S)
    ticks = round(seconds / TICK_S)
    started = time.perf_counter()
    for tick in range(ticks):
        if tick % flip == 0:
            target = [-t for t in target]
        for i in range(12):
            delta = target[i] - position[i]
            position[i] += most if delta > most else -most if delta < -most else delta
    return seconds / (time.perf_counter() - started)


def headless(seconds: float) -> float:
    from sim_bridge.sim.run import RunConfig, Simulation
    from sim_bridge.specs import seed_specs

    sim = Simulation(RunConfig(controller="afsm", gait="tripod", tick_s=TICK_S), seed_specs())
    started = time.perf_counter()
    sim.run_for(seconds)
    return seconds / (time.perf_counter() - started)


def prepare(db: Path, robots: int) -> dict[str, str]:
    env = {**os.environ, "LOM_DATABASE_URL": f"sqlite:///{db}"}
    for args in (["db", "upgrade"], ["seed", "elma", "--robots", str(robots)]):
        subprocess.run([str(BIN / "lom"), *args], env=env, check=True, capture_output=True)
    return {"LOM_DATABASE_URL": f"sqlite:///{db}", "LOM_SIM_MAX_RUNS": str(max(8, robots))}


def persisting(db: Path, seconds: float) -> float:
    """The bridge at speed max over SQLite: simulated seconds per wall second."""
    from lom.sims import SimCreate
    from sim_bridge.forwarding import RunOp
    from sim_bridge.runner import Runs
    from storage.config import Settings
    from storage.db import Database
    from storage.runtime.hub import Hub

    settings = Settings(database_url=f"sqlite:///{db}")
    database = Database.open(settings)

    async def go() -> float:
        hub = Hub(database, poll_s=settings.event_poll_s)
        await hub.start()
        runs = Runs(database, settings, hub)
        await runs.start()
        try:
            run = await runs.create(SimCreate(robot="elma"))
            started = time.monotonic()
            await runs.call(run.id, RunOp.start, {"speed": None})  # None: as fast as it goes
            await asyncio.sleep(seconds)
            stopped = await runs.call(run.id, RunOp.stop)
            return float(stopped["sim_time_s"]) / (time.monotonic() - started)
        finally:
            await runs.aclose()
            await hub.aclose()

    try:
        return asyncio.run(go())
    finally:
        database.dispose()


PACED_CLIENTS = 4
PACED_HZ = 50


def paced(url: str, seconds: int) -> float:
    """p99 (ms) of readers at a steady pace: four clients, 50 requests a second each."""

    async def client(latencies: list[float]) -> None:
        async with httpx.AsyncClient(timeout=10) as http:
            next_at = time.monotonic()
            end = next_at + seconds
            while next_at < end:
                started = time.perf_counter()
                got = await http.get(url)
                latencies.append((time.perf_counter() - started) * 1000)
                if got.status_code != 200:
                    raise SystemExit(f"{url} answered {got.status_code}")
                next_at += 1.0 / PACED_HZ
                await asyncio.sleep(max(0.0, next_at - time.monotonic()))

    async def run() -> list[float]:
        latencies: list[float] = []
        await asyncio.gather(*(client(latencies) for _ in range(PACED_CLIENTS)))
        return sorted(latencies)

    found = asyncio.run(run())
    return found[int(len(found) * 0.99)]


@dataclass
class Fleet:
    idle_wrk: float
    loaded_wrk: float
    wrk_rate: float
    idle_paced: float
    loaded_paced: float
    kept: float


def fleet(env: dict[str, str], robots: int, seconds: int) -> Fleet:
    """p99 of the LOM read idle and with ``robots`` runs at real time; how far they kept up."""
    server, base = start(["api.main:create_app", "--factory"], env, "/api/v1/health")
    try:
        rng = random.Random(5)
        node = f"elma-{rng.randint(2, robots)}-leg-l2" if robots > 1 else "elma-leg-l2"
        url = f"{base}/api/v1/nodes/{node}/lom"
        _, idle_wrk = wrk(url, seconds)
        idle_paced = paced(url, seconds)
        token = admin_token(env["LOM_DATABASE_URL"])
        auth = {"Authorization": f"Bearer {token}"}
        with httpx.Client(base_url=f"{base}/api/v1", headers=auth, timeout=30) as api:
            ids = []
            for k in range(1, robots + 1):
                robot = "elma" if k == 1 else f"elma-{k}"
                ids.append(api.post("/sims", json={"robot": robot}).json()["id"])
            for run in ids:
                api.post(f"/sims/{run}/start", json={"speed": 1})
            time.sleep(1.0)

            def simulated() -> float:
                return min(api.get(f"/sims/{run}").json()["sim_time_s"] for run in ids)

            before, started = simulated(), time.monotonic()
            loaded_paced = paced(url, seconds)
            kept = (simulated() - before) / (time.monotonic() - started)
            rate, loaded_wrk = wrk(url, seconds)
            for run in ids:
                api.post(f"/sims/{run}/stop")
        return Fleet(idle_wrk, loaded_wrk, rate, idle_paced, loaded_paced, kept)
    finally:
        server.terminate()
        server.wait(timeout=30)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=int, default=10, help="wall seconds per load phase")
    parser.add_argument("--robots", type=int, default=20)
    parser.add_argument("--sim-seconds", type=float, default=600.0, help="simulated, headless")
    args = smoke.parse(parser, seconds=1, robots=2, sim_seconds=5.0)
    ours = max(headless(args.sim_seconds) for _ in range(3))
    peer = max(bare(args.sim_seconds) for _ in range(3))
    print("One robot headless (AFSM, tripod, elma profile, 10 ms ticks), best of three:")
    print(f"  lom simulation            {ours:10.0f} simulated s per wall s")
    print(f"  bare six-leg state step   {peer:10.0f} simulated s per wall s")
    verdict = "ok" if ours >= 2000 else "MISS"
    print(f"  ours {ours:.0f} (target >= 2000), {ours / peer:.3f} of the bare step   [{verdict}]")
    OUT.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(dir=OUT))
    try:
        db = work / "sim.db"
        env = prepare(db, args.robots)
        rate = persisting(db, args.seconds)
        verdict = "ok" if rate >= 20 else "MISS"
        print(
            f"Persisting at 25 Hz to SQLite, speed max: {rate:.0f} simulated s per wall s   "
            f"(target >= 20) [{verdict}]"
        )
        if shutil.which("wrk") is None:
            raise SystemExit("the fleet needs wrk (make bench installs it)")
        f = fleet(env, args.robots, args.seconds)
        verdict = "ok" if f.loaded_paced <= 2 * f.idle_paced and f.kept > 0.95 else "MISS"
        print(f"{args.robots} robots at real time, each persisting at 25 Hz, one worker:")
        print(
            f"  GET /nodes/{{id}}/lom, {PACED_CLIENTS} readers at {PACED_HZ}/s each: p99 idle "
            f"{f.idle_paced:.2f} ms, with the fleet {f.loaded_paced:.2f} ms"
        )
        print(
            f"  the same under wrk -c8 (saturating): p99 idle {f.idle_wrk:.2f} ms, with the "
            f"fleet {f.loaded_wrk:.2f} ms ({f.wrk_rate:.0f} req/s)"
        )
        print(
            f"  the slowest run kept {f.kept:.2f} of real time under the paced readers; ratio "
            f"{f.loaded_paced / f.idle_paced:.2f} (target <= 2)   [{verdict}]"
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
