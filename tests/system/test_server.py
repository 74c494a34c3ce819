"""Against a real uvicorn process: concurrency across the pool, and a server the renders do not freeze."""

from __future__ import annotations

import base64
import io
import json
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest
from PIL import Image

from tests.conftest import ServerProcess, processes

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def server():
    with ServerProcess(workers=2, queue_size=32) as s:
        yield s


def _params(i: int) -> dict:
    # 16 distinct views of the sample scene, so a mix-up between requests would show.
    return {
        "width": 96,
        "height": 80,
        "camera": {"eye": [2.6 - 0.2 * i, 2.2, 3.2], "target": [0, 0.5, -0.5]},
        "samples": 8 + i,
    }


def _render(url: str, i: int) -> tuple[bytes, bytes, bytes]:
    """The three images' pixels (decoded: ISA-L's deflate, level 1, gave a worker a one-byte-longer stream
    for the same pixels once in a CI run, so the PNG bytes are not compared)."""
    r = httpx.post(url + "/v1/render", data={"params": json.dumps(_params(i))}, timeout=120)
    r.raise_for_status()
    images = r.json()["images"]
    ao, normal, depth = (_pixels(images[k]) for k in ("ao", "normal", "depth"))
    return ao, normal, depth


def _pixels(png_b64: str) -> bytes:
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(png_b64)))).tobytes()


def test_parallel_requests_equal_sequential_ones(server) -> None:
    sequential = [_render(server.url, i) for i in range(16)]
    with ThreadPoolExecutor(16) as ex:
        parallel = list(ex.map(lambda i: _render(server.url, i), range(16)))
    assert parallel == sequential  # the same pixels: each answer to its own request
    assert len(set(sequential)) == 16


def test_health_answers_while_every_worker_is_busy(server) -> None:
    heavy = {"width": 1024, "height": 1024, "samples": 128, "blur": True}
    stop = threading.Event()
    render_times: list[float] = []

    def load() -> None:
        while not stop.is_set():
            t0 = time.perf_counter()
            httpx.post(server.url + "/v1/render", data={"params": json.dumps(heavy)}, timeout=120)
            render_times.append(time.perf_counter() - t0)

    threads = [threading.Thread(target=load) for _ in range(3)]
    for t in threads:
        t.start()
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            busy = httpx.get(server.url + "/readyz", timeout=5).json()["busy"]
            if busy == 2:
                break
            time.sleep(0.05)
        assert busy == 2, "the load never occupied both workers"
        latencies = []
        for _ in range(20):
            t0 = time.perf_counter()
            assert httpx.get(server.url + "/healthz", timeout=5).status_code == 200
            latencies.append(time.perf_counter() - t0)
            time.sleep(0.02)
    finally:
        stop.set()
        for t in threads:
            t.join()
    latencies.sort()
    render_median = sorted(render_times)[len(render_times) // 2]
    # Not a speed limit: a frozen loop would make /healthz wait a whole render; it must not come close.
    assert latencies[len(latencies) // 2] < render_median / 10, (latencies, render_median)
    assert latencies[-1] < render_median / 2, (latencies, render_median)


def test_the_render_workers_run_below_the_server(server) -> None:
    """settings.worker_nice: each render worker's CPU priority is 5 below the server's, so that the server's
    loop gets a core at once while they are busy (the test above); bake workers are further below."""
    kids = [pid for pid, (ppid, _) in processes().items() if ppid == server.proc.pid]
    spawned = [pid for pid in kids if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes()]
    base = os.getpriority(os.PRIO_PROCESS, server.proc.pid)
    nices = sorted(os.getpriority(os.PRIO_PROCESS, pid) - base for pid in spawned)
    assert nices[:2] == [5, 5] and all(n in (5, 10) for n in nices), nices


def test_cpu_seconds_counts_the_workers_renders(server) -> None:
    # bench/load.py divides these by the renders to give each render's CPU cost (docs/performance.md): the
    # renders happen in the worker processes, so theirs must grow with them and the server's stay small.
    before = server.cpu_seconds()
    for i in range(4):
        r = httpx.post(
            server.url + "/v1/render",
            data={"params": json.dumps({**_params(i), "width": 512, "height": 512})},
            timeout=120,
        )
        r.raise_for_status()
    after = server.cpu_seconds()
    workers = after[1] - before[1]
    assert workers > 0.05  # four 512² renders cost the workers well over 50 ms of CPU
    assert after[0] >= before[0]


def _torus_ply() -> bytes:
    import trimesh

    return trimesh.creation.torus(1.0, 0.35, major_sections=48, minor_sections=24).export(file_type="ply")


def _view(url: str, mesh_id: str, i: int, **extra) -> int:
    eye = [3.0 * float(np.cos(0.7 * i)), 1.5, 3.0 * float(np.sin(0.7 * i))]
    camera = {"eye": eye, "target": [0, 0, 0]}
    body = {"mesh_id": mesh_id, "width": 64, "height": 64, "outputs": ["ao"], "camera": camera, **extra}
    r = httpx.post(url + "/v1/render", json=body, timeout=120)
    r.raise_for_status()
    return r.json()["meta"]["worker"]


def test_one_clients_views_of_a_mesh_stay_on_the_worker_that_holds_it(server) -> None:
    """Sequential views of a mesh go to the idle worker that already holds it (its GPU copy, level of
    detail and BVH), not to whichever worker waited longest: they alternated between the two before, and a
    dense scan's second view cost 2.05 s where a cached one costs 0.11-0.17. Views sent at once still go
    to both workers: a free worker is not left idle for a warm one."""
    r = httpx.post(server.url + "/v1/meshes", files={"mesh": ("torus.ply", _torus_ply())}, timeout=60)
    r.raise_for_status()
    mesh_id = r.json()["mesh_id"]
    workers = [_view(server.url, mesh_id, i) for i in range(6)]
    assert len(set(workers)) == 1, workers
    heavy = {"width": 384, "height": 384, "method": "hemisphere", "samples": 64}
    with ThreadPoolExecutor(4) as ex:
        concurrent = list(ex.map(lambda i: _view(server.url, mesh_id, i, **heavy), range(4)))
    assert set(concurrent) == {0, 1}, concurrent
