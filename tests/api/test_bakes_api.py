"""The bake routes over a real app (TestClient): every route, every bad input, progress, cancellation, a bake
worker that dies (once: retried; twice: failed), a full queue, expiry, and renders while a bake runs."""

from __future__ import annotations

import io
import json
import os
import signal
import struct
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
import trimesh
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.render.images import decode_png
from service.settings import Settings

MAX_TEXTURE = 512
MAX_SAMPLES = 512
MAX_RAYS = 1 << 26


def obj_text(mesh: trimesh.Trimesh, uv: np.ndarray | None = None) -> bytes:
    lines = [f"v {x:.7g} {y:.7g} {z:.7g}" for x, y, z in mesh.vertices]
    if uv is None:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    else:
        lines += [f"vt {u:.7g} {v:.7g}" for u, v in uv]
        lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in mesh.faces]
    return ("\n".join(lines) + "\n").encode()


def bumpy(subdivisions: int) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = m.vertices
    r = 1.0 + 0.3 * np.sin(6 * v[:, 0]) * np.sin(6 * v[:, 1]) * np.sin(6 * v[:, 2])
    return trimesh.Trimesh(v * r[:, None], m.faces, process=False)


SMALL = bumpy(2)  # 162 vertices
SMALL_OBJ = obj_text(SMALL)
# A planar projection as UVs (overlapping front and back: fine for a test of the plumbing)
UV_OBJ = obj_text(SMALL, (SMALL.vertices[:, :2] - SMALL.vertices[:, :2].min(0)) / np.ptp(SMALL.vertices[:, :2], 0))
BIG_OBJ = obj_text(bumpy(4))  # 5120 triangles: with LONG, seconds of work on this host
LONG = {"outputs": ["texture"], "texture_size": 512, "samples": 200}  # ~33 M rays
QUICK = {"texture_size": 64, "samples": 8, "margin_px": 2}


def wait_until(pred: Callable[[], Any], timeout: float = 60.0, what: str = "condition") -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


@pytest.fixture(scope="module")
def client() -> Iterator[TestClient]:
    settings = Settings(
        _env_file=None,
        workers=1,
        bake_workers=1,
        bake_queue_size=1,
        bake_max_texture_size=MAX_TEXTURE,
        bake_max_samples=MAX_SAMPLES,
        bake_max_rays=MAX_RAYS,
    )
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture(autouse=True)
def idle_store(client: TestClient) -> Iterator[None]:
    """Each test starts and ends with no bake queued or running."""
    yield
    store = client.app.state.bakes
    for bake_id, rec in list(store._jobs.items()):
        if rec.status in ("queued", "running"):
            client.delete(f"/v1/bakes/{bake_id}")
    wait_until(lambda: store.running == 0 and store.queued == 0, what="the store to go idle")


def submit(client: TestClient, params: dict[str, Any], mesh: bytes | None = SMALL_OBJ, name: str = "m.obj", **kw):
    files = {"mesh": (name, mesh)} if mesh is not None else None
    return client.post("/v1/bakes", data={"params": json.dumps(params)}, files=files, **kw)


def status(client: TestClient, bake_id: str) -> dict[str, Any]:
    r = client.get(f"/v1/bakes/{bake_id}")
    assert r.status_code == 200, r.text
    return r.json()


def finish(client: TestClient, bake_id: str, timeout: float = 120.0) -> dict[str, Any]:
    return wait_until(
        lambda: (s := status(client, bake_id))["status"] in ("done", "failed", "cancelled") and s,
        timeout,
        f"bake {bake_id} to finish",
    )


def start_long(client: TestClient) -> str:
    r = submit(client, LONG, BIG_OBJ)
    assert r.status_code == 202, r.text
    bake_id = r.json()["bake_id"]
    wait_until(lambda: status(client, bake_id)["progress"] > 0.05, what="the long bake to make progress")
    return bake_id


def worker_pid(client: TestClient) -> int:
    pid = client.app.state.bakes.workers[0].pid
    assert pid is not None
    return pid


# -- the happy path ----------------------------------------------------------------------------------------


def test_bake_round_trip(client):
    r = submit(client, {**QUICK, "uv": "file", "bits": 16}, UV_OBJ)
    assert r.status_code == 202, r.text
    body = r.json()
    assert r.headers["location"] == body["status_url"] == f"/v1/bakes/{body['bake_id']}"
    assert body["status"] == "queued"
    done = finish(client, body["bake_id"])
    assert done["status"] == "done" and done["progress"] == 1.0 and done["error"] is None, done
    assert set(done["result"]) == {"vertex_ao.npy", "mesh.ply", "texture.png", "mesh.glb"}
    assert done["info"]["uv"] == "file" and done["info"]["vertices"] == len(SMALL.vertices)
    assert done["params"]["radius"] > 0 and done["params"]["mesh_id"]
    assert done["attempts"] == 1 and done["expires_in_s"] > 0

    files = {name: client.get(url) for name, url in done["result"].items()}
    assert {n: f.status_code for n, f in files.items()} == dict.fromkeys(files, 200)
    ao = np.load(io.BytesIO(files["vertex_ao.npy"].content))
    assert ao.dtype == np.float32 and ao.shape == (len(SMALL.vertices),)  # one a `v` line, in order
    assert ao.min() >= 0 and ao.max() <= 1 and ao.min() < 0.95
    png = decode_png(files["texture.png"].content)
    assert files["texture.png"].headers["content-type"] == "image/png"
    assert png.shape == (64, 64) and png.dtype == np.uint16
    assert files["mesh.glb"].content[:4] == b"glTF" and files["mesh.glb"].headers["content-type"] == "model/gltf-binary"
    assert f"element vertex {len(SMALL.vertices)}".encode() in files["mesh.ply"].content[:400]
    assert "attachment" in files["mesh.ply"].headers["content-disposition"]

    assert client.delete(f"/v1/bakes/{body['bake_id']}").status_code == 204  # forget it
    assert client.get(f"/v1/bakes/{body['bake_id']}").status_code == 404
    assert client.get(done["result"]["texture.png"]).status_code == 404


def test_generated_uvs_and_vertex_only(client):
    gen = finish(client, submit(client, {**QUICK, "outputs": ["texture"]}).json()["bake_id"])
    assert gen["status"] == "done" and gen["info"]["uv"] == "generated" and gen["info"]["charts"] >= 1
    assert set(gen["result"]) == {"texture.png", "mesh.glb"}
    scene = trimesh.load_scene(io.BytesIO(client.get(gen["result"]["mesh.glb"]).content), file_type="glb")
    (g,) = scene.geometry.values()
    assert g.visual.uv is not None and len(g.faces) == len(SMALL.faces)  # the generated UVs travel in the glb

    vert = finish(client, submit(client, {"outputs": ["vertex"], "samples": 8}).json()["bake_id"])
    assert set(vert["result"]) == {"vertex_ao.npy", "mesh.ply"}
    r = client.get(f"/v1/bakes/{vert['bake_id']}/texture.png")
    assert r.status_code == 404 and "texture" in r.json()["detail"][0]["msg"]


def test_bake_by_mesh_id(client):
    up = client.post("/v1/meshes", files={"mesh": ("m.obj", SMALL_OBJ)})
    assert up.status_code == 201
    mesh_id = up.json()["mesh_id"]
    r = submit(client, {"mesh_id": mesh_id, "outputs": ["vertex"], "samples": 8}, mesh=None)
    assert r.status_code == 202, r.text
    done = finish(client, r.json()["bake_id"])
    ao = np.load(io.BytesIO(client.get(done["result"]["vertex_ao.npy"]).content))
    assert ao.shape == (len(SMALL.vertices),) and done["params"]["mesh_id"] == mesh_id
    assert client.delete(f"/v1/meshes/{mesh_id}").status_code == 204  # forgets the file as well
    gone = submit(client, {"mesh_id": mesh_id, "outputs": ["vertex"]}, mesh=None)
    assert gone.status_code == 404 and gone.json()["detail"][0]["loc"] == ["params", "mesh_id"]


def test_ground_darkens(client):
    a = finish(client, submit(client, {"outputs": ["vertex"], "samples": 32}).json()["bake_id"])
    b = finish(client, submit(client, {"outputs": ["vertex"], "samples": 32, "ground": True}).json()["bake_id"])
    ao_a, ao_b = (np.load(io.BytesIO(client.get(x["result"]["vertex_ao.npy"]).content)) for x in (a, b))
    low = SMALL.vertices[:, 1] < SMALL.vertices[:, 1].min() + 0.1
    assert ao_b[low].mean() < ao_a[low].mean() - 0.2


# -- bad input ---------------------------------------------------------------------------------------------


BAD = [
    ("no mesh", {}, None, 422, ["body", "mesh"], "needs a mesh"),
    ("mesh and mesh_id", {"mesh_id": "abc"}, SMALL_OBJ, 422, ["params", "mesh_id"], "not both"),
    ("unknown mesh_id", {"mesh_id": "0" * 64, "texture_size": 64}, None, 404, ["params", "mesh_id"], "upload it again"),
    ("uv file without uvs", {"uv": "file"}, SMALL_OBJ, 422, ["params", "uv"], "no texture coordinates"),
    ("texture over the limit", {"texture_size": 1024}, SMALL_OBJ, 422, ["params", "texture_size"], "512"),
    ("texture too small", {"texture_size": 8}, SMALL_OBJ, 422, ["params", "texture_size"], "16"),
    ("samples over the limit", {"samples": 4096}, SMALL_OBJ, 422, ["params", "samples"], "SSAO_BAKE_MAX_SAMPLES"),
    ("rays over the limit", {"texture_size": 512, "samples": 512}, SMALL_OBJ, 422, ["params", "texture_size"],
     "SSAO_BAKE_MAX_RAYS"),
    ("bits", {"bits": 12}, SMALL_OBJ, 422, ["params", "bits"], ""),
    ("outputs", {"outputs": ["normals"]}, SMALL_OBJ, 422, ["params", "outputs", 0], ""),
    ("empty outputs", {"outputs": []}, SMALL_OBJ, 422, ["params", "outputs"], ""),
    ("unknown field", {"resolution": 5}, SMALL_OBJ, 422, ["params", "resolution"], "unknown field"),
    ("negative radius", {"radius": -1}, SMALL_OBJ, 422, ["params", "radius"], ""),
    ("bad mesh", {}, b"v 0 0 0\nf 1 2 3\n", 422, ["body", "mesh"], "out of range"),
]  # fmt: skip


@pytest.mark.parametrize("case,params,mesh,code,loc,text", BAD, ids=[b[0] for b in BAD])
def test_bad_input(client, case, params, mesh, code, loc, text):
    r = submit(client, {"texture_size": 64, **params}, mesh)  # within this app's limit unless the case says
    assert r.status_code == code, r.text
    detail = r.json()["detail"][0]
    assert detail["loc"] == loc, detail
    assert text.lower() in detail["msg"].lower(), detail


def test_bad_bodies(client):
    r = client.post("/v1/bakes", data={"params": "{not json"}, files={"mesh": ("m.obj", SMALL_OBJ)})
    assert r.status_code == 400 and r.json()["detail"][0]["loc"] == ["params"]
    r = client.post("/v1/bakes", content=b"{}", headers={"content-type": "text/plain"})
    assert r.status_code == 415
    # a JSON body is the params object: without a mesh_id there is nothing to bake
    r = client.post("/v1/bakes", json={"samples": 8, "texture_size": 64})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "mesh"], r.text
    r = client.post("/v1/bakes", files={"file": ("m.obj", SMALL_OBJ)})  # the field is `mesh`
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "file"]


def test_unknown_bake_ids(client):
    for method, path in [("GET", "/v1/bakes/nope"), ("DELETE", "/v1/bakes/nope"), ("GET", "/v1/bakes/nope/mesh.glb")]:
        r = client.request(method, path)
        assert r.status_code == 404, (method, path, r.text)
        assert r.json()["detail"][0]["loc"] == ["path", "bake_id"]
    r = client.get("/v1/bakes/nope/secrets.txt")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["path", "name"]


# -- long work: progress, 409, cancellation, renders alongside -----------------------------------------------


def test_progress_moves_files_wait_and_cancellation_frees_the_worker(client):
    bake_id = start_long(client)
    first = status(client, bake_id)
    assert first["status"] == "running" and first["eta_s"] is not None
    r = client.get(f"/v1/bakes/{bake_id}/texture.png")
    assert r.status_code == 409 and "running" in r.json()["detail"][0]["msg"]
    wait_until(lambda: status(client, bake_id)["progress"] > first["progress"] + 0.02, what="progress to move")
    pid = worker_pid(client)

    t0 = time.monotonic()
    r = client.delete(f"/v1/bakes/{bake_id}")
    assert r.status_code == 202 and r.json()["stage"] == "cancelling"
    end = finish(client, bake_id, timeout=30)
    took = time.monotonic() - t0
    assert end["status"] == "cancelled" and end["result"] is None, end
    assert client.get(f"/v1/bakes/{bake_id}/texture.png").status_code == 409
    # cancelled between two trace chunks: the same worker takes the next bake at once
    nxt = finish(client, submit(client, QUICK).json()["bake_id"])
    assert nxt["status"] == "done" and worker_pid(client) == pid
    print(f"cancelled {took:.2f} s after the request")


def test_cancel_a_queued_bake_and_a_full_queue(client):
    running = start_long(client)
    queued = submit(client, QUICK)
    assert queued.status_code == 202
    full = submit(client, QUICK)  # SSAO_BAKE_QUEUE_SIZE=1: one may wait, the next is refused
    assert full.status_code == 429 and int(full.headers["retry-after"]) > 0
    assert "SSAO_BAKE_QUEUE_SIZE" in full.json()["detail"][0]["msg"]
    qid = queued.json()["bake_id"]
    r = client.delete(f"/v1/bakes/{qid}")
    assert r.status_code == 202 and r.json()["status"] == "cancelled"
    assert status(client, running)["status"] == "running"
    assert client.delete(f"/v1/bakes/{running}").status_code == 202


def test_renders_stay_responsive_while_a_bake_runs(client):
    bake_id = start_long(client)
    r = client.post("/v1/render", data={"params": json.dumps({"width": 64, "height": 64})})
    assert r.status_code == 200
    assert status(client, bake_id)["status"] == "running", "the render had to wait for the bake"


# -- worker death -------------------------------------------------------------------------------------------


def test_a_bake_survives_its_worker_dying_once(client):
    bake_id = start_long(client)
    os.kill(worker_pid(client), signal.SIGKILL)
    done = finish(client, bake_id, timeout=180)
    assert done["status"] == "done" and done["attempts"] == 2, done
    png = decode_png(client.get(done["result"]["texture.png"]).content)
    assert png.shape == (512, 512)


def test_a_bake_whose_worker_dies_twice_fails(client):
    bake_id = start_long(client)
    first = worker_pid(client)
    os.kill(first, signal.SIGKILL)
    wait_until(
        lambda: (s := status(client, bake_id))["attempts"] == 2 and s["progress"] > 0.05,
        what="the second attempt to make progress",
    )
    os.kill(worker_pid(client), signal.SIGKILL)
    end = finish(client, bake_id)
    assert end["status"] == "failed" and "died" in end["error"], end
    # the store goes on: a fresh worker for the next bake
    assert finish(client, submit(client, QUICK).json()["bake_id"])["status"] == "done"


# -- the store's bounds -------------------------------------------------------------------------------------


def test_finished_bakes_expire_and_are_bounded(client):
    store = client.app.state.bakes
    ttl, max_jobs = store.ttl_s, store.max_jobs
    try:
        a = finish(client, submit(client, {"outputs": ["vertex"], "samples": 4}).json()["bake_id"])
        store.ttl_s = 0.2
        time.sleep(0.3)
        assert client.get(f"/v1/bakes/{a['bake_id']}").status_code == 404  # expired
        store.ttl_s = ttl
        store.max_jobs = 2
        ids = [finish(client, submit(client, {"outputs": ["vertex"], "samples": 4}).json()["bake_id"])["bake_id"]]
        ids += [finish(client, submit(client, {"outputs": ["vertex"], "samples": 4}).json()["bake_id"])["bake_id"]]
        ids += [finish(client, submit(client, {"outputs": ["vertex"], "samples": 4}).json()["bake_id"])["bake_id"]]
        assert len(store) <= 2
        assert client.get(f"/v1/bakes/{ids[0]}").status_code == 404  # the oldest finished one made room
        assert client.get(f"/v1/bakes/{ids[-1]}").status_code == 200
    finally:
        store.ttl_s, store.max_jobs = ttl, max_jobs


def test_bake_ids_carry_the_routing_key(client):
    r = submit(client, {"outputs": ["vertex"], "samples": 4}, headers={"X-SSAO-Route-Key": "replica-key.1"})
    assert r.json()["bake_id"].endswith("-replica-key.1")
    r = submit(client, {"outputs": ["vertex"], "samples": 4}, headers={"X-SSAO-Mesh-Id": "bad key/../x"})
    bake_id = r.json()["bake_id"]
    assert "/" not in bake_id and len(bake_id.split("-", 1)[1]) == 32  # an unusable key is replaced
    finish(client, bake_id)


def test_client_bakes_and_follows(client):
    from service.client import Client

    c = Client(http=client)
    out = c.bake({**QUICK, "outputs": ["vertex"]}, mesh=SMALL_OBJ, progress=True)
    assert out["status"]["status"] == "done"
    assert np.load(io.BytesIO(out["files"]["vertex_ao.npy"])).shape == (len(SMALL.vertices),)
    mesh_id = c.upload(SMALL_OBJ, name="m.obj")
    out = c.bake({"outputs": ["vertex"], "samples": 4}, mesh_id=mesh_id)
    assert out["status"]["params"]["mesh_id"] == mesh_id


def test_glb_image_is_the_texture(client):
    done = finish(client, submit(client, {**QUICK, "outputs": ["texture"]}).json()["bake_id"])
    glb = client.get(done["result"]["mesh.glb"]).content
    (jlen,) = struct.unpack("<I", glb[12:16])
    tree = json.loads(glb[20 : 20 + jlen])
    view = tree["bufferViews"][tree["images"][0]["bufferView"]]
    start = 20 + jlen + 8 + view["byteOffset"]
    assert glb[start : start + view["byteLength"]] == client.get(done["result"]["texture.png"]).content


def test_bake_gauges_in_metrics(client):
    text = client.get("/metrics").text
    for name in ("ssao_bakes_queued", "ssao_bakes_running", "ssao_bakes_kept", "ssao_bake_worker_deaths"):
        assert f"\n{name} " in text, name
    deaths = float(text.split("\nssao_bake_worker_deaths ")[1].split()[0])
    assert deaths == client.app.state.bakes.restarts
