"""Upload once, render many: the mesh cache, mesh ids, batches, orbits and the Python client."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.client import Client, ServiceError
from service.render.images import decode_png
from service.settings import Settings
from tests.conftest import pixels, project_mesh, torus_obj

CAM = {"eye": [0.3, 0.2, 0.3], "target": [0, 0.1, 0]}


def _spot() -> tuple[str, bytes]:
    path = project_mesh("spot.obj")
    return path.name, path.read_bytes()


def _upload(client, mesh: tuple[str, bytes] | None = None, **form):
    return client.post("/v1/meshes", files={"mesh": mesh or _spot()}, data=form)


def test_upload_gives_a_content_id(client) -> None:
    a, b = _upload(client), _upload(client)
    assert a.status_code == b.status_code == 201
    ia, ib = a.json(), b.json()
    assert ia["mesh_id"] == ib["mesh_id"] and len(ia["mesh_id"]) == 64
    assert ia["triangles"] > 5000 and np.array(ia["bounds"]).shape == (2, 3)
    assert a.headers["location"] == f"/v1/meshes/{ia['mesh_id']}"
    flat = _upload(client, normals="flat").json()
    assert flat["mesh_id"] != ia["mesh_id"]  # normals are computed at upload, so they are part of the id
    got = client.get(f"/v1/meshes/{ia['mesh_id']}")
    assert got.status_code == 200 and got.json()["triangles"] == ia["triangles"]


def test_delete_then_unknown(client) -> None:
    mid = _upload(client, ("torus.obj", torus_obj())).json()["mesh_id"]
    assert client.delete(f"/v1/meshes/{mid}").status_code == 204
    for r in (client.get(f"/v1/meshes/{mid}"), client.delete(f"/v1/meshes/{mid}")):
        assert r.status_code == 404 and "upload it again" in r.json()["detail"][0]["msg"]
    r = client.post("/v1/render", data={"params": json.dumps({"mesh_id": mid, "camera": CAM})})
    assert r.status_code == 404 and r.json()["detail"][0]["loc"] == ["params", "mesh_id"]


def test_render_by_id_equals_render_by_upload_and_skips_the_gpu_upload(client) -> None:
    path = project_mesh("spot.obj")
    mid = _upload(client).json()["mesh_id"]
    params = {"camera": {"eye": [1.5, 0.7, 1.8], "target": [0, 0.1, 0.1]}, "width": 96, "height": 96}
    by_file = client.post(
        "/v1/render", data={"params": json.dumps(params)}, files={"mesh": (path.name, path.read_bytes())}
    )
    by_id = [client.post("/v1/render", data={"params": json.dumps({**params, "mesh_id": mid})}) for _ in range(4)]
    assert by_file.status_code == 200 and all(r.status_code == 200 for r in by_id)
    assert all(pixels(r.json()["images"]) == pixels(by_file.json()["images"]) for r in by_id)
    metas = [r.json()["meta"] for r in by_id]
    assert all(m["mesh_id"] == mid and m["timings_ms"]["parse"] == 0.0 for m in metas)
    # Two workers: each uploads the mesh to its GPU at most once, then reuses it.
    assert sum(m["mesh_uploaded"] for m in metas) <= 1  # the file render already put it on one worker


def test_lru_eviction_by_bytes_says_so() -> None:
    from service.api.app import create_app
    from service.scene.mesh import load_mesh

    torus = ("torus.obj", torus_obj())
    sizes = {mode: load_mesh(_spot()[1], "spot.obj", normals=mode).nbytes for mode in ("auto", "smooth")}
    small = load_mesh(torus[1], torus[0]).nbytes
    # Room for both spots and half of the torus: adding the torus must evict exactly one spot.
    budget = sizes["auto"] + sizes["smooth"] + small // 2
    app = create_app(Settings(_env_file=None, workers=1, mesh_cache_bytes=budget))
    with TestClient(app) as c:
        ids = [_upload(c, normals=mode).json()["mesh_id"] for mode in ("auto", "smooth")]
        assert all(c.get(f"/v1/meshes/{i}").status_code == 200 for i in ids)
        c.get(f"/v1/meshes/{ids[0]}")  # touch the first: the second becomes least recently used
        third = _upload(c, torus)
        assert third.status_code == 201
        gone = c.get(f"/v1/meshes/{ids[1]}")
        assert gone.status_code == 404 and "evicted" in gone.json()["detail"][0]["msg"]
        assert c.get(f"/v1/meshes/{ids[0]}").status_code == 200
        assert third.json()["cache_bytes"] <= third.json()["cache_limit_bytes"] == budget
        big = _upload(c, ("big-torus.obj", torus_obj(sections=200)))  # 80k triangles, over the whole cache
        assert big.status_code == 413 and "SSAO_MESH_CACHE_BYTES" in big.json()["detail"][0]["msg"]


def test_batch_of_cameras_answers_in_order(client) -> None:
    cams = [
        {"eye": [2.6, 2.2, 3.2], "target": [0, 0.5, -0.5]},
        {"eye": [-2.6, 1.5, 3.0], "target": [0, 0.5, -0.5]},
    ]
    batch = client.post("/v1/render", data={"params": json.dumps({"cameras": cams, "width": 64, "height": 64})})
    assert batch.status_code == 200, batch.text
    results = batch.json()["results"]
    assert len(results) == 2
    for cam, res in zip(cams, results, strict=True):
        single = client.post("/v1/render", data={"params": json.dumps({"camera": cam, "width": 64, "height": 64})})
        assert pixels(res["images"]) == pixels(single.json()["images"])
    one = client.post("/v1/render", data={"params": json.dumps({"cameras": cams[:1], "width": 16, "height": 16})})
    assert len(one.json()["results"]) == 1  # a batch is a batch even of one


def test_orbit_views_and_slices(client) -> None:
    mid = _upload(client).json()["mesh_id"]
    base = {"mesh_id": mid, "width": 48, "height": 48}
    full = client.post("/v1/render", data={"params": json.dumps({**base, "orbit": {"n": 6, "elevation_deg": 25}})})
    assert full.status_code == 200, full.text
    views = full.json()["results"]
    assert len(views) == 6
    depths = [decode_png(base64.b64decode(v["images"]["depth"])) for v in views]
    assert all((d != 65535).mean() > 0.1 for d in depths)  # the mesh is framed in every view
    assert len({d.tobytes() for d in depths}) == 6
    part = client.post(
        "/v1/render",
        data={"params": json.dumps({**base, "orbit": {"n": 6, "elevation_deg": 25, "first": 2, "count": 3}})},
    )
    assert [pixels(r["images"]) for r in part.json()["results"]] == [pixels(v["images"]) for v in views[2:5]]
    bad = client.post("/v1/render", data={"params": json.dumps({**base, "orbit": {"n": 6, "first": 5, "count": 3}})})
    assert bad.status_code == 422 and "outside" in bad.json()["detail"][0]["msg"]
    png = client.post("/v1/render/ao.png", data={"params": json.dumps({**base, "orbit": {"n": 2}})})
    assert png.status_code == 422


def test_too_many_cameras(client) -> None:
    r = client.post("/v1/render", data={"params": json.dumps({"orbit": {"n": 1000}, "width": 8, "height": 8})})
    assert r.status_code == 422 and "SSAO_MAX_CAMERAS" in r.json()["detail"][0]["msg"]


def test_python_client(client, tmp_path) -> None:
    c = Client(http=client)
    path = tmp_path / "torus.obj"
    path.write_bytes(torus_obj())
    mid = c.upload(path)
    assert c.mesh_info(mid)["mesh_id"] == mid
    views = c.render_many({"orbit": {"n": 10, "elevation_deg": 10}, "width": 32, "height": 32}, mesh_id=mid)
    assert len(views) == 10 and all(v["images"]["ao"][:8] == b"\x89PNG\r\n\x1a\n" for v in views)
    # An id the server forgot is re-uploaded from the client's copy, once, transparently.
    c.delete(mid)
    again = c.render({"camera": {"eye": [0, 0, 4], "target": [0, 0, 0]}, "width": 32, "height": 32}, mesh_id=mid)
    assert again["meta"]["mesh_id"] == mid
    with pytest.raises(ServiceError) as e:
        c.render({"width": 0})
    assert e.value.status == 422
    # A file given with a batch is uploaded once, then referenced by id.
    views = c.render_many(
        {"cameras": [{"eye": [0, 0, 4], "target": [0, 0, 0]}] * 3, "width": 16, "height": 16}, mesh=path
    )
    assert len(views) == 3 and len({v["meta"]["mesh_id"] for v in views}) == 1


def test_cli_render_against_a_url(client, tmp_path, monkeypatch) -> None:
    import service.client as client_module
    from service.cli import main

    mesh = tmp_path / "torus.obj"
    mesh.write_bytes(torus_obj())
    out = tmp_path / "out"
    monkeypatch.setattr(client_module.httpx, "Client", lambda **kw: client)
    monkeypatch.setattr(client_module.Client, "close", lambda self: None)  # the session's client stays open
    rc = main(
        [
            "render",
            str(mesh),
            "--orbit",
            "3",
            "--width",
            "24",
            "--height",
            "24",
            "--url",
            "http://testserver",
            "--out-dir",
            str(out),
        ]
    )
    assert rc == 0
    assert sorted(p.name for p in out.iterdir())[:4] == [
        "000_ao.png",
        "000_depth.png",
        "000_meta.json",
        "000_normal.png",
    ]
    assert len(list(out.glob("*_ao.png"))) == 3


def test_a_batch_larger_than_the_queue_is_admitted_whole() -> None:
    from service.api.app import create_app

    app = create_app(Settings(_env_file=None, workers=1, queue_size=1))
    with TestClient(app) as c:
        r = c.post("/v1/render", data={"params": json.dumps({"orbit": {"n": 12}, "width": 24, "height": 24})})
        assert r.status_code == 200, r.text
        assert len(r.json()["results"]) == 12


def test_cli_render_in_process_takes_negative_vectors(tmp_path) -> None:
    from service.cli import main

    out = tmp_path / "out"
    # A torus around (-2.5, 1.25, 4.1): negative coordinates, as real files have.
    mesh = tmp_path / "torus.obj"
    mesh.write_bytes(torus_obj(offset=(-2.5, 1.25, 4.1)))
    rc = main(
        [
            "render",
            str(mesh),
            "--eye",
            "-2.5,1.5,8.5",
            "--target",
            "-2.49,1.25,4.1",
            "--width",
            "32",
            "--height",
            "24",
            "--out-dir",
            str(out),
        ]
    )
    assert rc == 0
    meta = json.loads((out / "meta.json").read_text())
    assert (meta["width"], meta["height"]) == (32, 24) and meta["visible"]
    assert decode_png((out / "ao.png").read_bytes()).shape == (24, 32)
    assert main(["render", "/nonexistent.obj", "--eye", "1,1,1", "--out-dir", str(out)]) == 2
