"""Soak: a thousand renders in a row through a real server leave every answer 200, the processes' memory
flat and the workers' GL objects where they started.

Memory: VmRSS of the server and of each render worker after a warm-up of ``WARMUP`` renders and again at
the end; the growth must stay under ``RSS_GROWTH_BOUND``. Measured on 2 cores / llvmpipe (48x48, the mix
below, 1,000 renders in 7-9 s, three runs): server +0.2 .. +0.3 MiB; workers between -5.9 and +4.2 MiB
(llvmpipe's thread arenas breathe), hence a 16 MiB bound.

GL objects: the workers' ``stats`` probe (GL names a fresh object would get) before and after a few
hundred renders, read through the pool of an in-process app.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator

import httpx
import numpy as np
import pytest
import trimesh
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.render.methods import METHODS
from service.scene.samples import SampleName
from service.settings import Settings
from tests.conftest import ServerProcess, render_worker_pids, rss_bytes

pytestmark = pytest.mark.slow

MiB = 1024 * 1024
RENDERS = 1000
WARMUP = 100
RSS_GROWTH_BOUND = 16 * MiB  # per process, after the warm-up (measured: -6 .. +4.2 MiB, see above)

CAMERA = {"eye": [2.0, 1.5, 2.5], "target": [0.0, 0.0, 0.0]}
OUTPUT_SETS = [["ao"], ["normal"], ["depth"], ["ao", "normal"], ["ao", "normal", "depth"], ["normal", "depth"]]
METHOD_NAMES = sorted(METHODS)  # every method the service offers (hemisphere plus whatever else exists)


def _meshes() -> list[tuple[str, bytes]]:
    def obj(m: trimesh.Trimesh) -> bytes:
        return trimesh.exchange.obj.export_obj(m, include_normals=False).encode()

    open_box = trimesh.creation.box()
    open_box.update_faces(np.arange(len(open_box.faces)) >= 2)  # one side gone: a hole, capped (scene/solid.py)
    return [
        ("box.obj", obj(trimesh.creation.box())),
        ("open-box.obj", obj(open_box)),
        ("ball.obj", obj(trimesh.creation.icosphere(subdivisions=3))),
        ("ring.ply", trimesh.exchange.ply.export_ply(trimesh.creation.torus(1.0, 0.3), encoding="binary")),
    ]


def _requests(mesh_ids: list[str], n: int) -> Iterator[tuple[str, dict]]:
    """A deterministic mix: sample scenes and uploaded meshes by id, every method, blur on and off, output
    subsets, the JSON route and the PNG routes."""
    scenes = [{"sample": s.value} for s in SampleName] + [{"mesh_id": m, "camera": CAMERA} for m in mesh_ids]
    for i in range(n):
        outputs = OUTPUT_SETS[i % len(OUTPUT_SETS)]
        p = {
            **scenes[i % len(scenes)],
            "width": 48 + i % 3,  # a few sizes, so per-size state would show
            "height": 48,
            "method": METHOD_NAMES[(i // len(scenes)) % len(METHOD_NAMES)],
            "blur": i % 4 < 2,
        }
        if i % 11 == 3:
            yield f"/v1/render/{outputs[0]}.png", p
        else:
            yield "/v1/render", {**p, "outputs": outputs}


def _check(route: str, p: dict, r: httpx.Response) -> None:
    assert r.status_code == 200, f"{route} {p}: {r.status_code} {r.text[:300]}"
    if route.endswith(".png"):
        assert r.headers["content-type"] == "image/png" and r.content.startswith(b"\x89PNG")
    else:
        assert set(r.json()["images"]) == set(p["outputs"])


def _rss(server_pid: int, workers: list[int]) -> dict[str, int]:
    return {"server": rss_bytes(server_pid), **{f"worker {pid}": rss_bytes(pid) for pid in workers}}


def test_a_thousand_renders_keep_memory_flat() -> None:
    with ServerProcess(workers=2, queue_size=8) as s:
        workers = render_worker_pids(s.proc.pid)
        assert len(workers) == 2, workers
        with httpx.Client(base_url=s.url, timeout=60) as c:
            mesh_ids = []
            for name, data in _meshes():
                up = c.post("/v1/meshes", files={"mesh": (name, data)})
                assert up.status_code == 201, up.text
                mesh_ids.append(up.json()["mesh_id"])
        plan = list(_requests(mesh_ids, RENDERS))
        lanes = [plan[0::2], plan[1::2]]  # two clients at once keep both workers busy
        done = [0, 0]
        errors: list[BaseException] = []
        snapshot: dict[str, dict[str, int]] = {}
        warm = threading.Barrier(3)  # both lanes pause after the warm-up while the main thread measures
        resume = threading.Event()

        def lane(k: int) -> None:
            try:
                with httpx.Client(base_url=s.url, timeout=60) as c:
                    for route, p in lanes[k]:
                        if done[k] == WARMUP // 2:
                            warm.wait(120)
                            resume.wait(120)
                        _check(route, p, c.post(route, data={"params": json.dumps(p)}))
                        done[k] += 1
            except BaseException as exc:
                errors.append(exc)
                warm.abort()

        threads = [threading.Thread(target=lane, args=(k,), daemon=True) for k in range(2)]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        try:
            warm.wait(180)
            time.sleep(0.2)
            snapshot["warm"] = _rss(s.proc.pid, workers)
        except threading.BrokenBarrierError:
            pass  # a lane failed: its error is raised below
        finally:
            resume.set()
        for t in threads:
            t.join(300)
            assert not t.is_alive(), "a client hung"
        elapsed = time.perf_counter() - t0
        if errors:
            raise errors[0]
        assert sum(done) == RENDERS
        time.sleep(0.2)
        snapshot["end"] = _rss(s.proc.pid, workers)
        # The same workers served every request: a restart would reset their memory and hide a leak.
        assert render_worker_pids(s.proc.pid) == workers
        ready = httpx.get(s.url + "/readyz", timeout=5).json()
        assert ready["workers_alive"] == 2 and ready["busy"] == 0 and ready["queued"] == 0, ready

    growth = {k: snapshot["end"][k] - snapshot["warm"][k] for k in snapshot["warm"]}
    report = ", ".join(
        f"{k}: {snapshot['warm'][k] / MiB:.1f} -> {snapshot['end'][k] / MiB:.1f} MiB ({growth[k] / MiB:+.1f})"
        for k in growth
    )
    print(f"\n{RENDERS} renders in {elapsed:.1f} s ({RENDERS / elapsed:.0f}/s); RSS {report}")
    for k, g in growth.items():
        assert g < RSS_GROWTH_BOUND, f"{k} grew {g / MiB:.1f} MiB over {RENDERS - WARMUP} renders: {report}"


# -- GL objects -------------------------------------------------------------------------------------------
GL_RENDERS = 200
BUFFERS_PER_MESH = 3  # a cached mesh holds vertex, normal and index buffers (Pipeline._gpu_mesh)
CAP_BUFFERS = 1  # and an open one closed by caps its caps' (GpuMesh.caps_seen's occlusion query)


def _stats(client: TestClient) -> list[dict]:
    replies = client.portal.call(client.app.state.pool.control, ("stats",))
    assert all("error" not in r for r in replies), replies
    return replies


def test_gl_name_probe_is_stable_when_nothing_renders() -> None:
    # The probe makes and frees one object of each kind; asking twice in a row must give the same names,
    # or a creeping name says nothing about leaks. (Mesa hands out fresh names, never the lowest free one,
    # unless its `force_gl_names_reuse` option is on.)
    app = create_app(Settings(_env_file=None, workers=1))
    with TestClient(app) as c:
        first, second = _stats(c)[0], _stats(c)[0]
    assert first["gl_names"] == first["gl_names_baseline"], first
    assert second["gl_names"] == first["gl_names"], (first["gl_names"], second["gl_names"])


def test_gl_objects_return_to_their_baseline(monkeypatch) -> None:
    # Mesa reuses freed GL names only with force_gl_names_reuse (a driconf option read from the
    # environment, ignored by other drivers); with it the probe reads the lowest free name, so any object
    # a render forgets to release shows up as a name above the baseline.
    monkeypatch.setenv("force_gl_names_reuse", "true")
    app = create_app(Settings(_env_file=None, workers=2, worker_mesh_cache=8))
    with TestClient(app) as c:
        before = _stats(c)
        for w in before:
            assert w["gl_names"] == w["gl_names_baseline"], w
        mesh_ids = []
        for name, data in _meshes():
            up = c.post("/v1/meshes", files={"mesh": (name, data)})
            assert up.status_code == 201, up.text
            mesh_ids.append(up.json()["mesh_id"])
        # 4 samples + 4 meshes fit the workers' GPU mesh caches (8): nothing is evicted, so the cached
        # meshes' buffers are exactly the ones allowed above the baseline.
        for route, p in _requests(mesh_ids, GL_RENDERS):
            r = c.post(route, data={"params": json.dumps(p)})
            assert r.status_code == 200, f"{route} {p}: {r.text[:300]}"
        after = _stats(c)
    assert [w["pid"] for w in after] == [w["pid"] for w in before], "a worker was replaced mid-test"
    for w in after:
        base, names = w["gl_names_baseline"], w["gl_names"]
        capped = sum(m == mesh_ids[1] for m in w["meshes"])  # the open box
        expected = {**base, "buffer": base["buffer"] + BUFFERS_PER_MESH * len(w["meshes"]) + CAP_BUFFERS * capped}
        assert names == expected, f"worker {w['pid']} ({len(w['meshes'])} meshes cached): {names} vs {expected}"
    print(
        f"\nGL names after {GL_RENDERS} renders: "
        + "; ".join(f"{w['gl_names']} ({len(w['meshes'])} meshes)" for w in after)
    )
