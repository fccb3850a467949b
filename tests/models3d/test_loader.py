"""The loader's workers: a memory bound they cannot pass, a time limit, and no orphans."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
import trimesh

from lom.errors import Invalid, LimitExceeded
from models3d import loader
from models3d.cost import MeshLimits
from models3d.validate import inspect_mesh, inspect_upload

MEMORY = 1 << 30


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as status:
            return "State:\tZ" not in status.read()
    except FileNotFoundError:
        return False


def test_an_allocation_past_the_bound_fails_in_the_worker_not_here():
    before = loader.run(os.getpid, (), MEMORY, 30)
    assert before != os.getpid()
    with pytest.raises(LimitExceeded) as caught:
        loader.run(bytearray, (4 << 30,), MEMORY, 30)  # 4 GiB under a 1 GiB bound
    assert "LOM_MESH_LOAD_MEMORY_BYTES" in caught.value.message
    assert caught.value.extra["setting"] == "LOM_MESH_LOAD_MEMORY_BYTES"
    # the worker that ran out is replaced by a fresh one
    assert loader.run(os.getpid, (), MEMORY, 30) not in (before, os.getpid())


def test_a_call_past_its_seconds_is_killed():
    pid = loader.run(os.getpid, (), MEMORY, 30)
    started = time.monotonic()
    with pytest.raises(LimitExceeded) as caught:
        loader.run(time.sleep, (30,), MEMORY, 0.5)
    assert time.monotonic() - started < 10
    assert "LOM_MESH_LOAD_SECONDS" in caught.value.message
    assert loader.run(os.getpid, (), MEMORY, 30) > 0
    assert pid in loader.workers() or not _alive(pid)


def test_a_worker_that_dies_gives_invalid_and_is_replaced():
    with pytest.raises(Invalid) as caught:
        loader.run(os._exit, (3,), MEMORY, 30)
    assert "died" in caught.value.message
    assert inspect_mesh(trimesh.creation.box().export(file_type="stl"), "stl").faces == 12


def test_uploads_from_many_threads_share_the_pool():
    box = trimesh.creation.box().export(file_type="glb")
    with ThreadPoolExecutor(8) as threads:
        facts = list(threads.map(lambda _: inspect_upload(box, "box.glb", ""), range(16)))
    assert all(f is not None and f.faces == 12 for f in facts)
    assert len(loader.workers()) <= loader.WORKERS * 2  # at most one pool per memory bound


def test_shutdown_leaves_no_worker_behind():
    inspect_mesh(trimesh.creation.box().export(file_type="stl"), "stl", MeshLimits())
    pids = loader.workers()
    assert pids
    loader.shutdown()
    assert loader.workers() == []
    assert not any(_alive(pid) for pid in pids)
    # and the next read starts them again
    assert inspect_mesh(trimesh.creation.box().export(file_type="stl"), "stl").faces == 12


def test_workers_end_within_seconds_of_a_killed_server():
    script = (
        "import os, sys, time\n"
        "from models3d import loader\n"
        "print(loader.run(os.getpid, (), 1 << 30, 30), flush=True)\n"
        "time.sleep(60)\n"
    )
    with subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE) as server:
        try:
            assert server.stdout is not None
            worker = int(server.stdout.readline())
            assert _alive(worker)
        finally:
            server.send_signal(signal.SIGKILL)  # no atexit: the worker must notice by itself
            server.wait()
    deadline = time.monotonic() + 10
    while _alive(worker) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(worker)
