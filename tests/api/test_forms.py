"""Multipart forms read strictly (service.api.forms): a cut-short or unterminated body is a 400 and nothing is
rendered; only the fields a route names are accepted, each once and of its kind (file or text)."""

from __future__ import annotations

import http.client
import json

import pytest
from fastapi import APIRouter, FastAPI, Form
from fastapi.testclient import TestClient

from service.api import errors
from service.api.deps import MeshFile, RenderForm
from service.api.forms import FormRoute
from tests.conftest import ServerProcess, pixels, project_mesh

BOUNDARY = "ssaoBoundary7MA4YWxk"
CTYPE = f"multipart/form-data; boundary={BOUNDARY}"
TRI = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
PARAMS = {"camera": {"eye": [0.3, 0.3, 2], "target": [0.3, 0.3, 0]}, "width": 16, "height": 16}


def _part(name: str, data: bytes, filename: str | None = None) -> bytes:
    disp = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
    return f"--{BOUNDARY}\r\nContent-Disposition: {disp}\r\n\r\n".encode() + data + b"\r\n"


def _whole(params: dict, mesh: bytes = TRI) -> bytes:
    closing = f"--{BOUNDARY}--\r\n".encode()
    return _part("params", json.dumps(params).encode()) + _part("mesh", mesh, "tri.obj") + closing


WHOLE = _whole(PARAMS)
CUT = {
    # the params part arrived whole; the body stops inside the mesh part
    "inside-the-mesh": WHOLE[: WHOLE.index(b"v 1 0 0") + 3],
    # every part whole, the closing boundary never came
    "no-closing-boundary": WHOLE[: WHOLE.index(f"--{BOUNDARY}--".encode())],
    "cut-in-the-closing-boundary": WHOLE[: WHOLE.index(f"--{BOUNDARY}--".encode()) + 6],
    "cut-in-a-part-header": WHOLE[: WHOLE.index(b'name="mesh"') + 4],
    "empty-body": b"",
}


# -- a minimal app with the same form machinery (no render pool: fast, and shows the check is reusable) -----
def _mini_app() -> FastAPI:
    app = FastAPI()
    errors.install(app)
    router = APIRouter(route_class=FormRoute)

    @router.post("/bake", dependencies=[RenderForm])
    async def bake(mesh: MeshFile = None, params: str | None = Form(None)) -> dict:
        return {"params": params, "mesh": None if mesh is None else len(await mesh.read())}

    app.include_router(router)
    return app


@pytest.fixture(scope="module")
def mini() -> TestClient:
    return TestClient(_mini_app())


def _raw(client: TestClient, route: str, body: bytes, ctype: str = CTYPE):
    return client.post(route, content=body, headers={"content-type": ctype})


def test_a_whole_body_is_read(mini) -> None:
    r = _raw(mini, "/bake", WHOLE)
    assert r.status_code == 200, r.text
    assert r.json() == {"params": json.dumps(PARAMS), "mesh": len(TRI)}
    # An empty form (the closing boundary alone, as a browser sends it) is whole too.
    assert _raw(mini, "/bake", f"--{BOUNDARY}--\r\n".encode()).json() == {"params": None, "mesh": None}
    # RFC 2046 allows an epilogue after the closing boundary.
    assert _raw(mini, "/bake", WHOLE + b"an epilogue\r\n").status_code == 200


@pytest.mark.parametrize("case", list(CUT))
def test_a_cut_short_body_is_a_400_that_says_so(mini, case: str) -> None:
    r = _raw(mini, "/bake", CUT[case])
    assert r.status_code == 400, r.text
    (d,) = r.json()["detail"]
    assert d["loc"] == ["body"] and d["type"] == "malformed_multipart", d
    assert f"closing boundary (--{BOUNDARY}--)" in d["msg"] and "cut short" in d["msg"], d


@pytest.mark.parametrize("case", list(CUT))
@pytest.mark.parametrize("route", ["/v1/render", "/v1/render/ao.png", "/v1/meshes"])
def test_the_service_never_renders_a_cut_short_upload(client, route: str, case: str) -> None:
    # Before: 200 with the built-in still-life (the params part dropped with the mesh).
    r = _raw(client, route, CUT[case])
    assert r.status_code == 400, f"{r.status_code} {r.text[:200]}"
    assert "closing boundary" in r.json()["detail"][0]["msg"]


def test_the_whole_body_renders_the_uploaded_mesh(client) -> None:
    r = _raw(client, "/v1/render", WHOLE)
    assert r.status_code == 200, r.text
    meta = r.json()["meta"]
    assert meta["sample"] is None and meta["triangles"] == 1 and meta["width"] == 16


def _socket_post(port: int, route: str, payload: bytes) -> tuple[int, bytes]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
    try:
        conn.request("POST", route, body=payload, headers={"Content-Type": CTYPE})
        resp = conn.getresponse()
        return resp.status, resp.read()
    finally:
        conn.close()


def test_a_cut_short_upload_over_a_real_socket_is_a_400() -> None:
    """The same through uvicorn: a client sends a body whose Content-Length matches what it has, cut inside
    the mesh (a proxy or a client library that gave up half way)."""
    mesh = project_mesh("spot.obj").read_bytes()
    body = _whole({**PARAMS, "camera": {"eye": [2.2, 0.6, -2.0], "target": [0, 0.05, 0.15]}}, mesh)
    with ServerProcess(workers=1) as server:
        status, data = _socket_post(server.port, "/v1/render/ao.png", body[: len(body) // 2])
        assert status == 400 and "closing boundary" in json.loads(data)["detail"][0]["msg"], data[:300]
        status, data = _socket_post(server.port, "/v1/render/ao.png", body)
        assert status == 200 and data[:8] == b"\x89PNG\r\n\x1a\n", data[:300]


# -- which fields ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("files", "data", "loc", "words"),
    [
        # curl -F file=@scene.obj: before, 200 and the built-in still-life with the user's camera
        ({"file": ("scene.obj", TRI)}, None, ["body", "file"], ["unknown form field `file`", "`mesh`", "`params`"]),
        ({"meshe": ("scene.obj", TRI)}, None, ["body", "meshe"], ["did you mean `mesh`?"]),
        (None, {"param": "{}"}, ["body", "param"], ["did you mean `params`?"]),
        (None, {"colour": "red"}, ["body", "colour"], ["unknown form field `colour`"]),
        (None, {"mesh": "scene.obj"}, ["body", "mesh"], ["must be a file part", "mesh=@"]),
        ({"params": ("params.json", b"{}")}, None, ["body", "params"], ["must be a text field"]),
        (
            [("mesh", ("a.obj", TRI)), ("mesh", ("b.obj", TRI))],
            None,
            ["body", "mesh"],
            ["more than once"],
        ),
    ],
    ids=["file", "misspelt-file", "misspelt-text", "unknown-text", "mesh-as-text", "params-as-file", "twice"],
)
def test_only_the_named_fields_are_accepted(mini, client, files, data, loc, words) -> None:
    for c, route in ((mini, "/bake"), (client, "/v1/render"), (client, "/v1/render/depth.png")):
        r = c.post(route, files=files, data=data)
        assert r.status_code == 422, f"{route}: {r.status_code} {r.text[:200]}"
        (d,) = r.json()["detail"]
        assert d["loc"] == loc, d
        assert all(w in d["msg"] for w in words), d


def test_the_mesh_upload_route_names_its_own_fields(client) -> None:
    r = client.post("/v1/meshes", files={"mesh": ("tri.obj", TRI)}, data={"normal": "flat"})
    assert r.status_code == 422
    (d,) = r.json()["detail"]
    assert d["loc"] == ["body", "normal"] and "did you mean `normals`?" in d["msg"]
    assert "`crease_angle_deg`" in d["msg"]
    ok = client.post("/v1/meshes", files={"mesh": ("tri.obj", TRI)}, data={"normals": "flat"})
    assert ok.status_code == 201, ok.text


def test_not_a_form_is_a_415_naming_what_to_send(mini, client) -> None:
    for c, route in ((mini, "/bake"), (client, "/v1/render")):
        r = c.post(route, content=b"width=64", headers={"content-type": "text/plain"})
        assert r.status_code == 415, r.text
        (d,) = r.json()["detail"]
        assert d["loc"] == ["header", "Content-Type"] and "multipart/form-data" in d["msg"]
        assert "application/json body: the `params` object" in d["msg"], d
    # a route without a `params` field takes no JSON body
    r = client.post("/v1/meshes", json={"normals": "flat"})
    assert r.status_code == 415 and "application/json" not in r.json()["detail"][0]["msg"].split("with")[1], r.text


def test_a_json_body_is_the_params_field(mini, client) -> None:
    """application/json (or a +json type): the body is the `params` object, as if sent as that form field."""
    r = mini.post("/bake", json=PARAMS)
    assert json.loads(r.json()["params"]) == PARAMS and r.json()["mesh"] is None
    vendor = _raw(mini, "/bake", json.dumps(PARAMS).encode(), "application/vnd.example+json; charset=utf-8")
    assert vendor.json() == {"params": json.dumps(PARAMS), "mesh": None}
    assert _raw(mini, "/bake", b"  ", "application/json").json() == {"params": None, "mesh": None}
    small = {"sample": "crease", "width": 32, "height": 24, "outputs": ["depth"]}
    as_json = client.post("/v1/render/depth.png", json=small)
    as_form = client.post("/v1/render/depth.png", data={"params": json.dumps(small)})
    assert as_json.status_code == 200 and pixels({"d": as_json.content}) == pixels({"d": as_form.content})
    bad = _raw(client, "/v1/render", b"\xff{}", "application/json")
    assert bad.status_code == 400 and bad.json()["detail"][0]["type"] == "json_invalid", bad.text
    for body, status, loc in (
        (b"[1]", 422, ["params"]),
        (b"{bad", 400, ["params"]),
        (b'{"width": 0}', 422, ["params", "width"]),
    ):
        r = _raw(client, "/v1/render", body, "application/json")
        assert r.status_code == status and r.json()["detail"][0]["loc"] == loc, r.text


def test_a_form_route_without_formroute_is_caught_by_its_first_test() -> None:
    """The check needs the strict parser; a router that forgot route_class=FormRoute fails loudly."""
    app = FastAPI()
    router = APIRouter()

    @router.post("/x", dependencies=[RenderForm])
    async def x(params: str | None = Form(None)) -> dict:
        return {}

    app.include_router(router)
    with pytest.raises(RuntimeError, match="route_class=FormRoute"):
        TestClient(app).post("/x", data={"params": "{}"})
