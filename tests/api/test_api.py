"""The HTTP API through TestClient: renders, single-image routes, metadata, and every error path."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest

from service.render import auto
from service.render.images import decode_png
from tests.conftest import project_mesh

# The README's Spot example (meshes/spot.obj ships with the project), at a smaller size.
SPOT_PARAMS = {
    "camera": {"eye": [2.2, 0.6, -2.0], "target": [0, 0.05, 0.15], "fov_y_deg": 40},
    "radius": 0.5,
    "width": 256,
    "height": 256,
}


def _post(client, params=None, mesh: tuple[str, bytes] | None = None, route: str = "/v1/render"):
    data = {} if params is None else {"params": params if isinstance(params, str) else json.dumps(params)}
    files = {"mesh": mesh} if mesh else None
    return client.post(route, data=data, files=files)


def _detail(resp) -> dict:
    body = resp.json()
    assert body.get("detail"), body
    return body["detail"][0]


def test_first_request_needs_no_file(client) -> None:
    r = client.post("/v1/render")
    assert r.status_code == 200, r.text
    body = r.json()
    assert set(body["images"]) == {"ao", "normal", "depth"}
    meta = body["meta"]
    # no method named: the chart's choice for this hardware class (service/render/auto.py::default_choice),
    # half resolution allowed (an 8-bit AO image of 512x512)
    c = auto.default_choice(meta["renderer"], True, ("full", "half"))
    assert meta["sample"] == "still-life" and meta["method"] == c.method and meta["samples"] == c.samples
    assert meta["ao_resolution"] == ("half" if c.ao_scale < 1 else "full")
    assert meta["note"].startswith("default (no method given)")
    assert meta["near"] < meta["far"] and meta["near_far_fitted"]
    assert {"parse", "queue", "gbuffer", "ao", "blur", "readback", "encode"} <= set(meta["timings_ms"])
    ao = decode_png(base64.b64decode(body["images"]["ao"]))
    normal = decode_png(base64.b64decode(body["images"]["normal"]))
    depth = decode_png(base64.b64decode(body["images"]["depth"]))
    assert ao.dtype == np.uint8 and ao.shape == (512, 512)
    assert normal.dtype == np.uint8 and normal.shape == (512, 512, 4)
    assert depth.dtype == np.uint16 and depth.shape == (512, 512)
    surface = normal[..., 3] == 255
    assert 0.3 < surface.mean() < 1.0
    # The three images describe the same pixels: background agrees everywhere.
    assert np.array_equal(surface, depth != 65535)
    assert np.all(ao[~surface] == 255)
    assert ao[surface].min() < 200  # the still life has contact shadows
    # the AO rays traced on the CPU: rtao's phased trace takes fewer than every AO texel's rays (the still
    # life's open floor), the screen-space methods none
    texels = surface.sum() * (c.ao_scale**2)
    if c.method == "rtao":
        assert 0.25 * texels * c.samples < meta["rays_traced"] < 0.9 * texels * c.samples
    else:
        assert meta["rays_traced"] == 0
    params = {"method": "hemisphere", "outputs": ["ao"], "width": 64, "height": 64}
    hemi = client.post("/v1/render", data={"params": json.dumps(params)}).json()["meta"]
    assert hemi["rays_traced"] == 0


def test_spot_curl_example(client) -> None:
    path = project_mesh("spot.obj")
    r = _post(client, SPOT_PARAMS, (path.name, path.read_bytes()), "/v1/render/ao.png")
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png"
    meta = json.loads(r.headers["x-ssao-meta"])
    assert meta["triangles"] == 5856 and meta["radius"] == 0.5
    assert float(r.headers["x-ssao-far"]) == pytest.approx(meta["far"])
    ao = decode_png(r.content)
    assert ao.shape == (256, 256)
    # The README's camera frames Spot: it fills much of the frame, centred (coverage from the normal image).
    normal = decode_png(
        base64.b64decode(_post(client, SPOT_PARAMS, (path.name, path.read_bytes())).json()["images"]["normal"])
    )
    on = normal[..., 3] == 255
    rows, cols = np.nonzero(on)
    # Measured: 29% of the pixels, a box 67% wide and 81% tall, centred within 4%. (The bunny example it
    # replaces covered a small patch off-centre.)
    assert on.mean() > 0.2 and max(np.ptp(cols), np.ptp(rows)) / 256 > 0.7 and np.ptp(rows) / 256 < 0.98
    assert abs(cols.mean() / 256 - 0.5) < 0.1 and abs(rows.mean() / 256 - 0.5) < 0.1
    # Spot floats and is mostly convex: its AO is light, darker where the legs and head meet the body
    # (measured: darkest 76, 21% of the surface below 240).
    assert ao[on].min() < 150 and (ao[on] < 240).mean() > 0.1


@pytest.mark.parametrize("output", ["normal", "depth"])
def test_single_image_routes_skip_unused_passes(client, output: str) -> None:
    r = _post(client, {"width": 64, "height": 48}, route=f"/v1/render/{output}.png")
    assert r.status_code == 200, r.text
    meta = json.loads(r.headers["x-ssao-meta"])
    assert "ao" not in meta["timings_ms"] and "blur" not in meta["timings_ms"]
    img = decode_png(r.content)
    assert img.shape[:2] == (48, 64)


def test_pose_camera_and_intrinsics_match_the_equivalent_look_at(client) -> None:
    from service.scene.camera import look_at

    eye, target = [2.6, 2.2, 3.2], [0, 0.5, -0.5]
    pose = look_at(eye, target, [0, 1, 0]).tolist()
    w, h = 96, 64
    fy = 0.5 * h / np.tan(np.radians(45) / 2)
    a = _post(client, {"camera": {"eye": eye, "target": target}, "width": w, "height": h})
    b = _post(client, {"camera": {"camera_to_world": pose, "fov_y_deg": 45}, "width": w, "height": h})
    c = _post(
        client,
        {
            "camera": {"camera_to_world": pose, "intrinsics": {"fx": fy, "fy": fy, "cx": w / 2, "cy": h / 2}},
            "width": w,
            "height": h,
        },
    )
    for r in (a, b, c):
        assert r.status_code == 200, r.text
    da, db, dc = (decode_png(base64.b64decode(r.json()["images"]["depth"])).astype(int) for r in (a, b, c))
    assert np.abs(da - db).max() <= 1 and np.abs(da - dc).max() <= 1


def test_explicit_near_far_are_used(client) -> None:
    r = _post(client, {"width": 32, "height": 32, "near": 0.5, "far": 20.0})
    meta = r.json()["meta"]
    assert (meta["near"], meta["far"], meta["near_far_fitted"]) == (0.5, 20.0, False)


def test_mesh_outside_the_view_gives_an_empty_image(client) -> None:
    r = _post(client, {"width": 32, "height": 32, "camera": {"eye": [0, 1, 50], "target": [0, 1, 100]}})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["meta"]["visible"] is False
    assert np.all(decode_png(base64.b64decode(body["images"]["ao"])) == 255)
    assert np.all(decode_png(base64.b64decode(body["images"]["depth"])) == 65535)


@pytest.mark.parametrize(
    ("params", "status", "loc", "text"),
    [
        ("{not json", 400, ["params"], "not valid json"),
        ("[1, 2]", 422, ["params"], "json object"),
        ({"width": 0}, 422, ["params", "width"], "greater than or equal to 1"),
        ({"width": 100000}, 422, ["params", "width"], "ssao_max_side"),
        ({"width": 4000, "height": 4000}, 422, ["params", "width"], "ssao_max_pixels"),
        ({"samples": 100000}, 422, ["params", "samples"], "exceeds the limit"),
        ({"method": "magic"}, 422, ["params", "method"], "input should be"),
        ({"colour": "red"}, 422, ["params", "colour"], "unknown field `colour`"),
        ({"widht": 64}, 422, ["params", "widht"], "did you mean `width`?"),
        ({"outputs": []}, 422, ["params", "outputs"], "at least 1"),
        ({"outputs": ["ao", "ao"]}, 422, ["params", "outputs"], "must not repeat"),
        ({"outputs": ["albedo"]}, 422, ["params", "outputs", 0], "input should be"),
        ({"radius": -1}, 422, ["params", "radius"], "greater than 0"),
        ({"near": 2, "far": 1}, 422, ["params", "near"], "near (2) must be less than far (1)"),
        ({"sample": "../../etc/passwd"}, 422, ["params", "sample"], "input should be"),
        (
            {"camera": {"eye": [1, 1, 1], "target": [1, 1, 1]}},
            422,
            ["params", "camera", "target"],
            "coincide",
        ),
        (
            {"camera": {"eye": [0, 5, 0], "target": [0, 0, 0], "up": [0, 1, 0]}},
            422,
            ["params", "camera", "up"],
            "parallel",
        ),
        (
            {"camera": {"eye": [0, 0, 5], "target": [0, 0, 0], "fov_y_deg": 180}},
            422,
            ["params", "camera", "fov_y_deg"],
            "less than 180",
        ),
        (
            {"camera": {"eye": [0, 0, 5], "target": [0, 0, 0], "fov_y_deg": 0}},
            422,
            ["params", "camera", "fov_y_deg"],
            "greater than 0",
        ),
        (
            {"camera": {"eye": [0, 0, "nan"], "target": [0, 0, 0]}},
            422,
            ["params", "camera", "eye", 2],
            "finite",
        ),
        (
            {"camera": {"camera_to_world": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}},
            422,
            ["params", "camera", "camera_to_world"],
            "orthonormal",
        ),
        (
            {"camera": {"camera_to_world": [[1, 0, 0], [0, 1, 0]]}},
            422,
            ["params", "camera", "camera_to_world"],
            "must be a 4x4 row-major matrix",
        ),
        ({"mesh_id": "0" * 64}, 404, ["params", "mesh_id"], "upload it again"),
        # an orbit's camera out of reach of floats (found by the fuzzing of JSON bodies: a 500 before)
        ({"orbit": {"n": 2, "fov_y_deg": 5e-324}}, 422, ["params", "orbit", "fov_y_deg"], "too far to render"),
        ({"orbit": {"n": 2, "distance": 1e300}}, 422, ["params", "orbit", "distance"], "too far to render"),
    ],
)
def test_bad_params_name_the_field(client, params, status, loc, text) -> None:
    r = _post(client, params)
    assert r.status_code == status, r.text
    d = _detail(r)
    assert d["loc"][: len(loc)] == loc, d
    assert text in d["msg"].lower(), d


@pytest.mark.parametrize("size", [(128, 80), (80, 128)])
def test_upload_without_a_camera_is_framed(client, size) -> None:
    """A file and no camera: the mesh framed from the front turned towards +x and above, as close as its
    vertices fit both fields of view with a 5% margin and centred (views.framing); meta.note says so and
    gives the eye, meta.camera agrees."""
    w, h = size
    spot = ("spot.obj", project_mesh("spot.obj").read_bytes())
    r = _post(client, {"width": w, "height": h, "outputs": ["normal"]}, spot)
    assert r.status_code == 200, r.text
    meta = r.json()["meta"]
    assert "no camera given: the mesh framed from eye " in meta["note"], meta["note"]
    eye = json.loads(meta["note"].split("framed from eye ")[1].split(" towards")[0])
    c2w = np.asarray(meta["camera"]["camera_to_world"])
    assert np.allclose(c2w[:3, 3], eye, atol=1e-3)
    assert c2w[1, 3] > 0 and c2w[0, 3] > 0 and c2w[2, 3] > 0  # above, towards +x, in front (+z)
    assert meta["camera"]["fov_y_deg"] == pytest.approx(45.0)
    surface = decode_png(base64.b64decode(r.json()["images"]["normal"]))[..., 3] == 255
    assert 0.1 < surface.mean() < 0.6, surface.mean()
    # the whole mesh in frame, a margin to spare on every side
    assert not (surface[:2].any() or surface[-2:].any() or surface[:, :2].any() or surface[:, -2:].any())
    # and no more: along the axis that limits it the mesh spans the frame but for the margin, centred (the
    # bounding sphere framed left 15 and 9 of the 80 rows free)
    gaps = []
    for axis, n in ((1, h), (0, w)):  # rows, then columns
        hit = np.flatnonzero(surface.any(axis=axis))
        gaps.append((int(hit[0]), n - 1 - int(hit[-1]), n))
    tight = min(gaps, key=lambda g: (g[0] + g[1]) / g[2])
    assert max(tight[0], tight[1]) <= 0.05 * tight[2] / 2 + 2 and abs(tight[0] - tight[1]) <= 2, gaps
    # the single-image routes take it too
    png = _post(client, {"width": w, "height": h}, spot, "/v1/render/ao.png")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"


def test_bad_mesh_is_a_422_naming_the_problem(client) -> None:
    r = _post(client, {"camera": {"eye": [0, 0, 3], "target": [0, 0, 0]}}, ("x.obj", b"v 0 0 0\nf 1 2 9\n"))
    assert r.status_code == 422
    d = _detail(r)
    assert d["loc"] == ["body", "mesh"] and "out of range" in d["msg"]


def test_wrong_route_and_method(client) -> None:
    assert client.post("/v1/render/albedo.png").status_code == 422
    assert client.get("/v1/render").status_code == 405


def test_health_and_readiness(client) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz").json()
    assert ready["status"] == "ready" and ready["workers_alive"] == ready["workers"] == 2
    assert ready["renderer"] and ready["renderer"] != "unknown"


def test_samples_are_listed(client) -> None:
    names = {s["name"] for s in client.get("/v1/samples").json()["samples"]}
    assert {"still-life", "cornell-box", "stairs", "crease"} <= names


def test_guard_band_sees_occluders_just_off_screen(client) -> None:
    # The crease sample's wall stands at z = -2; looking down at the floor before it, only the wall's foot is
    # in the frame's top rows and most of it is just above: without a guard band those rows look too open.
    cam = {"eye": [0, 1.0, -0.6], "target": [0, 0, -1.2], "fov_y_deg": 50}
    # (a screen-space method: the default traces rays, which see the wall whatever the frame)
    base = {"sample": "crease", "camera": cam, "width": 64, "height": 64, "radius": 0.5, "blur": False}
    base["method"] = "hemisphere"
    plain = _post(client, base).json()
    guarded = _post(client, {**base, "guard_band": 0.25}).json()
    assert guarded["meta"]["width"] == 64 and guarded["meta"]["guard_band_px"] == [16, 16]
    a = decode_png(base64.b64decode(plain["images"]["ao"])).astype(float)
    b = decode_png(base64.b64decode(guarded["images"]["ao"])).astype(float)
    assert b.shape == a.shape == (64, 64)
    # Same G-buffer inside the frame (a wider frustum, same rays per pixel) ...
    da = decode_png(base64.b64decode(plain["images"]["depth"])).astype(float) * plain["meta"]["far"]
    db = decode_png(base64.b64decode(guarded["images"]["depth"])).astype(float) * guarded["meta"]["far"]
    assert np.abs(da - db).max() / 65535 < 2 * max(plain["meta"]["far"], guarded["meta"]["far"]) / 65535
    # ... and the top rows, nearest the unseen wall, are darker only with the guard band.
    assert b[:4].mean() < a[:4].mean() - 20  # measured: 205 -> 163
    assert abs(b[-8:].mean() - a[-8:].mean()) < 3  # far from any edge effect: unchanged
