"""The outputs users want as numbers, through the API (issue 14): formats per output (png8, png16, npy,
exr), float depth and world positions, 16-bit AO at the float estimate's precision, single-output
routes, a ground plane, and the CLI's flags for each camera form and format."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest
import trimesh

from service.render import images
from service.render.raytrace import Tracer
from service.scene import camera as cm
from service.scene.samples import get_sample

SMALL = {"width": 72, "height": 56}


def _post(client, params: dict, route: str = "/v1/render", mesh: tuple[str, bytes] | None = None):
    return client.post(route, data={"params": json.dumps(params)}, files={"mesh": mesh} if mesh else None)


def _ok(r) -> dict:
    assert r.status_code == 200, r.text
    return r.json()


def _out(body: dict, name: str):
    return images.decode(base64.b64decode(body["images"][name]), body["meta"]["formats"][name])


def test_png16_ao_carries_the_float_estimate(client) -> None:
    base = {**SMALL, "outputs": ["ao"], "method": "gtao"}
    f = _ok(_post(client, {**base, "formats": {"ao": "npy"}}))
    p16 = _ok(_post(client, {**base, "formats": {"ao": "png16"}}))
    ex = _ok(_post(client, {**base, "formats": {"ao": "exr"}}))
    ao = _out(f, "ao")
    ao16 = _out(p16, "ao")
    assert ao.dtype == np.float32 and ao16.dtype == np.uint16 and ao.shape == (56, 72)
    assert f["meta"]["formats"] == {"ao": "npy"} and p16["meta"]["formats"] == {"ao": "png16"}
    assert np.abs(ao16 / 65535.0 - ao).max() <= 0.5 / 65535 + 1e-7
    assert np.array_equal(_out(ex, "ao")["Y"], ao)
    # Not the 8-bit value widened: far more than 256 levels, most of them off the multiples of 257.
    levels = np.unique(ao16)
    # (measured 925 levels on these 4032 pixels through the 5-tap surface-aware denoiser)
    assert len(levels) > 600 and np.mean(levels % 257 != 0) > 0.9
    # Unblurred, the 8-bit AO is the float AO rounded (the float path changes only the precision).
    f0 = _ok(_post(client, {**base, "blur": False, "formats": {"ao": "npy"}}))
    p8 = _ok(_post(client, {**base, "blur": False}))
    assert np.abs(_out(p8, "ao") / 255.0 - _out(f0, "ao")).max() <= 0.5 / 255 + 1e-6


def test_float_depth_position_and_normals(client) -> None:
    s = get_sample("still-life")
    body = _ok(
        _post(
            client,
            {
                **SMALL,
                "outputs": ["depth", "position", "normal"],
                "formats": {"depth": "npy", "position": "npy", "normal": "npy"},
            },
        )
    )
    again = _ok(
        _post(
            client,
            {
                **SMALL,
                "outputs": ["depth", "position", "normal"],
                "formats": {"depth": "exr", "position": "exr", "normal": "exr"},
            },
        )
    )
    packed = _ok(_post(client, {**SMALL, "outputs": ["depth", "normal"]}))
    depth, pos, nrm = _out(body, "depth"), _out(body, "position"), _out(body, "normal")
    assert depth.dtype == pos.dtype == nrm.dtype == np.float32
    surface = _out(packed, "normal")[..., 3] == 255
    assert np.array_equal(depth > 0, surface) and np.array_equal(np.isfinite(pos[..., 0]), surface)
    assert np.all(depth[~surface] == 0) and np.all(nrm[~surface] == 0)
    # EXR holds the same floats (channels Z, and R, G, B, A: A = 1 on the surface).
    ex_pos = _out(again, "position")["RGBA"]
    assert np.array_equal(_out(again, "depth")["Z"], depth)
    assert np.allclose(ex_pos[..., :3][surface], pos[surface]) and np.array_equal(ex_pos[..., 3] == 1, surface)
    assert np.allclose(_out(again, "normal")["RGBA"][..., :3], nrm)
    # The float depth and the 16-bit one describe the same surface, to the 16-bit step.
    far = packed["meta"]["far"]
    d16 = _out(packed, "depth").astype(np.float64) / 65535 * far
    assert np.abs(d16 - depth)[surface].max() <= far / 65535
    # Float normals are the served normal image's vectors (8 bits there).
    served = _out(packed, "normal")[..., :3].astype(np.float64) / 255 * 2 - 1
    assert np.abs(served - nrm)[surface].max() <= 1.01 / 255
    # World positions lie on the mesh: the ray of each pixel hits the mesh there.
    cam = body["meta"]["camera"]
    c2w = np.array(cam["camera_to_world"])
    eye = c2w[:3, 3]
    tracer = Tracer(s.geometry.vertices, s.geometry.faces)
    idx = np.flatnonzero(surface.ravel())
    p = pos.reshape(-1, 3)[idx]
    d = p - eye
    t, _, _ = tracer.first_hit(np.broadcast_to(eye, p.shape), d)
    dist = np.linalg.norm(d, axis=1)
    # Silhouette pixels may hit another surface; nearly all agree to 1e-4 of their distance.
    assert np.mean(np.abs(t - dist) <= 1e-4 * dist) > 0.97
    # And the view depth is the distance along the view axis.
    forward = -c2w[:3, 2]
    assert np.allclose(d @ forward, depth.ravel()[idx], rtol=1e-5)


@pytest.mark.parametrize(
    ("formats", "outputs", "loc"),
    [
        ({"position": "png8"}, ["position"], ["params", "formats", "position"]),
        ({"position": "png16"}, ["position"], ["params", "formats", "position"]),
        ({"depth": "png8"}, ["depth"], ["params", "formats", "depth"]),
        ({"normal": "png16"}, ["normal"], ["params", "formats", "normal"]),
        ({"ao": "jpeg"}, ["ao"], ["params", "formats", "ao"]),
        ({"albedo": "png8"}, ["ao"], ["params", "formats", "albedo"]),
        ({"depth": "npy"}, ["ao"], ["params", "formats", "depth"]),
    ],
)
def test_a_format_an_output_cannot_have_is_a_422(client, formats, outputs, loc) -> None:
    r = _post(client, {**SMALL, "outputs": outputs, "formats": formats})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"][0]
    assert detail["loc"] == loc
    if loc[-1] in outputs:  # a format the output cannot have: says what it can be
        assert all(f in detail["msg"] for f in images.FORMATS[loc[-1]])
    elif loc[-1] in images.FORMATS:  # an output not asked for
        assert "outputs does not ask for" in detail["msg"]


def test_single_output_routes(client) -> None:
    r = _post(client, SMALL, "/v1/render/position.npy")
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    pos = images.decode(r.content, "npy")
    assert pos.shape == (56, 72, 3) and json.loads(r.headers["x-ssao-meta"])["formats"] == {"position": "npy"}
    r = _post(client, SMALL, "/v1/render/depth.exr")
    assert r.status_code == 200 and r.headers["content-type"] == "image/x-exr"
    assert images.decode(r.content, "exr")["Z"].shape == (56, 72)
    r = _post(client, {**SMALL, "formats": {"ao": "png16"}}, "/v1/render/ao.png")
    assert r.status_code == 200 and images.decode_png(r.content).dtype == np.uint16
    r = _post(client, SMALL, "/v1/render/bent_normal.png")
    assert r.status_code == 200 and images.decode_png(r.content).shape == (56, 72, 4)
    # A format the route cannot answer, or no PNG form at all, says which route to use.
    r = _post(client, {**SMALL, "formats": {"depth": "npy"}}, "/v1/render/depth.png")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["params", "formats", "depth"]
    assert "depth.npy" in r.json()["detail"][0]["msg"]
    r = _post(client, SMALL, "/v1/render/position.png")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:2] == ["path", "output"]


def _ball() -> trimesh.Trimesh:
    b = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    b.apply_translation((0.2, 1.5, -0.3))  # floating: its lowest point at y = 1.0
    return b


def _ball_renders(client, views_: list[dict], **extra) -> list[dict]:
    mesh = ("ball.obj", trimesh.exchange.obj.export_obj(_ball()).encode())
    params = {"cameras": views_, "width": 64, "height": 64, "radius": 0.4, **extra}
    r = _post(client, params, mesh=mesh)
    assert r.status_code == 200, r.text
    return r.json()["results"]


ABOVE = {"eye": [2.2, 2.6, 2.2], "target": [0.2, 1.1, -0.3], "fov_y_deg": 40}


BELOW = {"eye": [2.2, -1.5, 2.2], "target": [0.2, 1.2, -0.3], "fov_y_deg": 40}


@pytest.mark.parametrize("method", ["gtao", "reference"])
def test_ground_is_drawn_and_occludes(client, method: str) -> None:
    base = {"method": method, "outputs": ["ao", "normal"], "formats": {"ao": "npy"}}
    (plain,) = _ball_renders(client, [ABOVE], **base)
    (floor,) = _ball_renders(client, [ABOVE], ground=True, **base)
    (hidden,) = _ball_renders(client, [ABOVE], ground={"visible": False}, **base)
    m0 = _out(plain, "normal")[..., 3] == 255
    m1 = _out(floor, "normal")[..., 3] == 255
    mh = _out(hidden, "normal")[..., 3] == 255
    assert m1.sum() > 2 * m0.sum() and np.all(m1 >= m0)  # the floor is drawn around the ball
    assert np.array_equal(mh, m0)  # an invisible floor is in no output
    a0, a1, ah = _out(plain, "ao"), _out(floor, "ao"), _out(hidden, "ao")
    assert np.all(ah[~m0] == 1) and np.all(_out(hidden, "normal")[~m0] == 0)
    # The ball's underside darkens once the floor is there, visible or not; the floor gets a contact shadow.
    assert a1[m0].mean() < a0[m0].mean() - 0.01 and ah[m0].mean() < a0[m0].mean() - 0.01
    assert a1[m1 & ~m0].min() < 0.7
    assert floor["meta"]["ground"]["visible"] and not hidden["meta"]["ground"]["visible"]
    assert floor["meta"]["triangles"] == plain["meta"]["triangles"]  # the mesh's own count
    # From below, an invisible floor does not hide the ball (a visible one does). Rays still meet it, so
    # the reference darkens the underside; a screen-space method sees only what is drawn, so not there.
    (plain_b,) = _ball_renders(client, [BELOW], **base)
    (hidden_b,) = _ball_renders(client, [BELOW], ground={"visible": False}, **base)
    (floor_b,) = _ball_renders(client, [BELOW], ground=True, **base)
    mb = _out(plain_b, "normal")[..., 3] == 255
    assert mb.sum() > 100 and np.array_equal(_out(hidden_b, "normal")[..., 3] == 255, mb)
    ab0, abh = _out(plain_b, "ao"), _out(hidden_b, "ao")
    if method == "reference":
        assert abh[mb].mean() < ab0[mb].mean() - 0.01
    else:
        assert np.abs(abh - ab0).max() < 0.03  # only the depth step moved (the floor widens far)
    assert (_out(floor_b, "normal")[..., 3] == 255).mean() > 0.5


def test_ground_fields_are_validated(client) -> None:
    for bad, loc in [
        ({"normal": [0, 0, 0]}, ["params", "ground", "normal"]),
        ({"point": [0, 0]}, ["params", "ground", "point"]),
        ({"visible": "sometimes"}, ["params", "ground", "visible"]),
        ({"height": 2}, ["params", "ground", "height"]),
    ]:
        r = _post(client, {**SMALL, "ground": bad})
        assert r.status_code == 422, r.text
        got = r.json()["detail"][0]["loc"]
        assert got[:2] == loc[:2] and loc[-1] in got, got


def test_cli_takes_each_form(tmp_path) -> None:
    from service.cli import main

    c2w = cm.look_at((2.3, 1.7, 3.1), (0, 0.4, -0.4), (0, 1, 0))
    flip = np.diag([1.0, -1, -1, 1])
    k = [40.0, 0, 23.5, 0, 40.0, 15.5, 0, 0, 1]
    w2c = np.linalg.inv(c2w @ flip).ravel().tolist()
    runs = {
        "cv": ["--opencv-K", ",".join(map(str, k)), "--world-to-camera", ",".join(map(str, w2c))],
        "ortho": ["--eye", "2.3,1.7,3.1", "--target", "0,0.4,-0.4", "--ortho-height", "4", "--ground"],
        "fmt": ["--eye", "2.3,1.7,3.1", "--format", "ao=png16", "--format", "depth=npy", "--outputs", "ao,depth"],
    }
    frames = [{"transform_matrix": c2w.tolist(), "file_path": "a.png"}] * 2
    (tmp_path / "transforms.json").write_text(json.dumps({"fl_x": 40.0, "w": 48, "h": 32, "frames": frames}))
    runs["tf"] = ["--transforms", str(tmp_path / "transforms.json")]
    for name, flags in runs.items():
        size = [] if name == "tf" else ["--width", "48", "--height", "32"]
        assert main(["render", "--sample", "still-life", *flags, *size, "--out-dir", str(tmp_path / name)]) == 0
    meta = json.loads((tmp_path / "cv" / "meta.json").read_text())
    assert meta["camera"]["intrinsics"] == {"fx": 40.0, "fy": 40.0, "cx": 24.0, "cy": 16.0}
    meta = json.loads((tmp_path / "ortho" / "meta.json").read_text())
    assert meta["camera"]["projection"] == "orthographic" and meta["camera"]["ortho_height"] == pytest.approx(4)
    assert meta["ground"] is not None
    assert images.decode_png((tmp_path / "fmt" / "ao.png").read_bytes()).dtype == np.uint16
    assert np.load(tmp_path / "fmt" / "depth.npy").shape == (32, 48)
    assert sorted(p.name for p in (tmp_path / "tf").glob("*_ao.png")) == ["000_ao.png", "001_ao.png"]
    assert json.loads((tmp_path / "tf" / "001_meta.json").read_text())["frame"] == {"index": 1, "file_path": "a.png"}
    # A user's mistake is one line and exit status 2.
    for flags in (["--transforms", str(tmp_path / "missing.json")], ["--opencv-K", ",".join(map(str, k))]):
        assert main(["render", "--sample", "still-life", *flags, "--out-dir", str(tmp_path / "bad")]) == 2


def test_half_resolution_serves_every_output_format_and_projection(client) -> None:
    """ao_resolution "half" with float AO (16-bit PNG, .npy, .exr), bent normals and an orthographic camera:
    each served at half resolution (the upsample carries AO in either precision and bent normals), by
    /v1/render and by the single-image routes alike."""
    base = {"sample": "crease", "width": 32, "height": 32, "ao_resolution": "half"}
    ortho = {"eye": [2, 2, 2], "target": [0, 0, 0], "projection": "orthographic", "ortho_height": 2.0}
    for extra in ({}, {"formats": {"ao": "png16"}}, {"camera": ortho}, {"outputs": ["ao", "bent_normal"]}):
        r = client.post("/v1/render", data={"params": json.dumps({**base, **extra})})
        assert r.status_code == 200, (extra, r.text)
        assert r.json()["meta"]["ao_resolution"] == "half"
    for route in ("/v1/render/ao.npy", "/v1/render/ao.exr", "/v1/render/bent_normal.png"):
        r = client.post(route, data={"params": json.dumps(base)})
        assert r.status_code == 200, (route, r.text)
        assert json.loads(r.headers["x-ssao-meta"])["ao_resolution"] == "half"
    assert client.post("/v1/render/ao.png", data={"params": json.dumps(base)}).status_code == 200
