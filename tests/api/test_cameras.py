"""The cameras users bring, through the API (issue 14): OpenCV / COLMAP K + world-to-camera and pose
conventions, nerfstudio / instant-ngp transforms.json, orthographic fields; each new field's 4xx."""

from __future__ import annotations

import base64
import json
import math

import numpy as np
import pytest

from service.render import images
from service.scene import camera as cm
from tests.conftest import pixels

FLIP = np.diag([1.0, -1.0, -1.0, 1.0])


EYE, TARGET = (2.3, 1.7, 3.1), (0.1, 0.3, 0.0)  # the still-life sample, from an unusual side


W, H = 80, 60


def _post(client, params: dict):
    return client.post("/v1/render", data={"params": json.dumps(params)})


def _batch(client, params: dict) -> list[dict]:
    r = _post(client, params)
    assert r.status_code == 200, r.text
    return r.json()["results"]


def _loc(r) -> list:
    assert r.status_code == 422, r.text
    return r.json()["detail"][0]["loc"]


def test_three_camera_forms_give_byte_identical_images(client) -> None:
    fov = 50.0
    c2w = cm.look_at(EYE, TARGET, (0, 1, 0))  # what the service builds from the look-at form
    fy = 0.5 * H / math.tan(math.radians(fov) / 2)
    k = [[fy, 0.0, W / 2 - 0.5], [0.0, fy, H / 2 - 0.5], [0.0, 0.0, 1.0]]  # OpenCV: centres at integers
    cams = [
        {"eye": EYE, "target": TARGET, "fov_y_deg": fov},
        {"camera_to_world": c2w.tolist(), "fov_y_deg": fov},
        {"camera_to_world": (c2w @ FLIP).tolist(), "convention": "opencv", "fov_y_deg": fov},
        {"convention": "opencv", "K": k, "world_to_camera": np.linalg.inv(c2w @ FLIP).tolist()},
    ]
    for method in ("gtao", "rtao"):
        results = _batch(client, {"cameras": cams, "width": W, "height": H, "method": method})
        assert all(pixels(r["images"]) == pixels(results[0]["images"]) for r in results), method
        img = images.decode_png(base64.b64decode(results[0]["images"]["ao"]))
        # a real, shaded view, not an empty one (rtao, cast from the exact triangles, leaves open surfaces at
        # exactly 255: measured 19% of the pixels shaded)
        assert img.min() < 200 and (img < 255).mean() > 0.1
    # An off-centre principal point and unequal focal lengths, as calibrations have them.
    intr = {"fx": 70.0, "fy": 64.0, "cx": 37.0, "cy": 33.5}
    kk = [[70.0, 0.0, 36.5], [0.0, 64.0, 33.0], [0.0, 0.0, 1.0]]
    results = _batch(
        client,
        {
            "cameras": [
                {"camera_to_world": c2w.tolist(), "intrinsics": intr},
                {"K": kk, "world_to_camera": np.linalg.inv(c2w @ FLIP).tolist()},
            ],
            "width": W,
            "height": H,
        },
    )
    assert pixels(results[0]["images"]) == pixels(results[1]["images"])
    assert results[1]["meta"]["camera"]["intrinsics"] == intr


def _transforms_file() -> tuple[dict, list[dict]]:
    """A transforms.json as nerfstudio writes it (intrinsics at the top, one frame with its own, extra
    keys everywhere) and the same views as `cameras` with pinhole intrinsics."""
    poses = [cm.look_at(e, TARGET, (0, 1, 0)) for e in [EYE, (-2.0, 1.2, 2.8), (0.5, 3.0, 2.0)]]
    top = {"fl_x": 61.0, "fl_y": 59.5, "cx": 41.0, "cy": 29.0, "w": W, "h": H}
    file = {
        **top,
        "camera_model": "OPENCV",
        "k1": 0.0,
        "k2": 0.0,
        "p1": 0.0,
        "p2": 0.0,
        "applied_transform": [[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0]],
        "ply_file_path": "sparse_pc.ply",
        "frames": [
            {"file_path": f"images/frame_{i:05d}.png", "transform_matrix": p.tolist(), "colmap_im_id": i}
            for i, p in enumerate(poses)
        ],
    }
    file["frames"][2].update({"fl_x": 55.0, "fl_y": 55.0, "cx": 40.0, "cy": 30.0})
    cams = []
    for i, p in enumerate(poses):
        lens = file["frames"][i] if i == 2 else top
        intr = {"fx": lens["fl_x"], "fy": lens["fl_y"], "cx": lens["cx"], "cy": lens["cy"]}
        cams.append({"camera_to_world": p.tolist(), "intrinsics": intr})
    return file, cams


def test_transforms_frames_equal_the_same_poses_sent_as_cameras(client) -> None:
    file, cams = _transforms_file()
    outputs = ["ao", "normal", "depth"]
    got = _batch(client, {"transforms": file, "outputs": outputs})  # the file's own w x h
    want = _batch(client, {"cameras": cams, "width": W, "height": H, "outputs": outputs})
    assert len(got) == len(want) == 3
    for g, w in zip(got, want, strict=True):
        assert pixels(g["images"]) == pixels(w["images"])
        assert (g["meta"]["width"], g["meta"]["height"]) == (W, H)
    assert [g["meta"]["frame"] for g in got] == [
        {"index": i, "file_path": f"images/frame_{i:05d}.png"} for i in range(3)
    ]


def test_transforms_camera_angle_x_fallback(client) -> None:
    """instant-ngp's NeRF-synthetic files give only camera_angle_x (and no w, h: the request's size)."""
    angle = 0.8
    pose = cm.look_at(EYE, TARGET, (0, 1, 0))
    file = {"camera_angle_x": angle, "frames": [{"file_path": "./train/r_0", "transform_matrix": pose.tolist()}]}
    f = 0.5 * W / math.tan(angle / 2)
    cams = [{"camera_to_world": pose.tolist(), "intrinsics": {"fx": f, "fy": f, "cx": W / 2, "cy": H / 2}}]
    got = _batch(client, {"transforms": file, "width": W, "height": H})
    want = _batch(client, {"cameras": cams, "width": W, "height": H})
    assert pixels(got[0]["images"]) == pixels(want[0]["images"])


def test_transforms_distortion_is_reported_not_applied(client) -> None:
    file, _ = _transforms_file()
    file["k1"] = -0.05
    (got,) = _batch(client, {"transforms": {**file, "frames": file["frames"][:1]}, "outputs": ["depth"]})
    assert "k1" in got["meta"]["note"] and "not applied" in got["meta"]["note"]


def test_the_client_chunks_transforms_and_keeps_frame_indices(client) -> None:
    from service.client import BATCH_CHUNK, Client

    file, _ = _transforms_file()
    frames = file["frames"] * 4  # 12 frames: two requests
    assert len(frames) > BATCH_CHUNK
    views_ = Client(http=client).render_many(
        {"transforms": {**file, "frames": frames}, "outputs": ["depth"], "width": 16, "height": 12}
    )
    assert [v["meta"]["frame"]["index"] for v in views_] == list(range(12))
    assert pixels(views_[3]["images"]) == pixels(views_[0]["images"])


_RIGID = np.eye(4)


_RIGID[2, 3] = 5.0


_K = [[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]]


@pytest.mark.parametrize(
    ("params", "field"),
    [
        (
            {"camera": {"K": [[60.0, 0, 31.5, 0], [0, 60, 23.5, 0], [0, 0, 1, 0]], "world_to_camera": _RIGID.tolist()}},
            "K",
        ),
        ({"camera": {"K": [[60.0, 0.5, 31.5], [0, 60, 23.5], [0, 0, 1]], "world_to_camera": _RIGID.tolist()}}, "K"),
        ({"camera": {"K": _K, "world_to_camera": (_RIGID * 2).tolist()}}, "world_to_camera"),
        ({"camera": {"K": _K, "world_to_camera": np.diag([1.0, 1, -1, 1]).tolist()}}, "world_to_camera"),
        ({"camera": {"K": _K}}, "world_to_camera"),
        ({"camera": {"camera_to_world": np.diag([2.0, 2, 2, 1]).tolist(), "convention": "opencv"}}, "camera_to_world"),
        ({"camera": {"camera_to_world": _RIGID.tolist(), "convention": "colmap"}}, "convention"),
        (
            {"camera": {"eye": [0, 0, 5], "target": [0, 0, 0], "projection": "orthographic", "ortho_height": 0}},
            "ortho_height",
        ),
        (
            {"camera": {"eye": [0, 0, 5], "target": [0, 0, 0], "projection": "orthographic", "ortho_height": -2}},
            "ortho_height",
        ),
        ({"camera": {"eye": [0, 0, 5], "target": [0, 0, 0], "projection": "orthographic"}}, "ortho_height"),
        ({"camera": {"eye": [0, 0, 5], "target": [0, 0, 0], "ortho_height": 2}}, "ortho_height"),
        ({"camera": {"eye": [0, 0, 5], "target": [0, 0, 0], "projection": "fisheye"}}, "projection"),
        ({"transforms": {"fl_x": 50, "frames": []}}, "frames"),
        ({"transforms": {"fl_x": 50}}, "frames"),
        ({"transforms": {"frames": [{"transform_matrix": _RIGID.tolist()}]}}, "fl_x"),
        ({"transforms": {"fl_x": 50, "frames": [{"transform_matrix": (_RIGID * 3).tolist()}]}}, "transform_matrix"),
        (
            {
                "transforms": {
                    "fl_x": 50,
                    "camera_model": "OPENCV_FISHEYE",
                    "frames": [{"transform_matrix": _RIGID.tolist()}],
                }
            },
            "camera_model",
        ),
        ({"transforms": {"fl_x": 50, "w": 9000, "h": 10, "frames": [{"transform_matrix": _RIGID.tolist()}]}}, "w"),
        ({"transforms": {"fl_x": 50, "frames": [{"transform_matrix": _RIGID.tolist()}] * 65}}, "frames"),
    ],
)
def test_camera_fields_are_validated(client, params: dict, field: str) -> None:
    size = {} if "transforms" in params else {"width": 16, "height": 16}  # transforms: the file's own
    loc = _loc(_post(client, {**params, **size}))
    assert field in loc, loc


def test_transforms_and_cameras_exclude_each_other(client) -> None:
    file, cams = _transforms_file()
    r = _post(client, {"transforms": file, "cameras": cams})
    assert r.status_code == 422 and "transforms" in r.json()["detail"][0]["msg"]
    r = client.post("/v1/render/ao.png", data={"params": json.dumps({"transforms": file})})
    assert "transforms" in _loc(r)


def test_the_readme_transforms_example_renders(client) -> None:
    """docs/examples/spot-transforms.json (the README's example, nerfstudio's layout) frames Spot in each view."""
    from tests.conftest import PROJECT_MESHES

    root = PROJECT_MESHES.parent
    file = json.loads((root / "docs/examples/spot-transforms.json").read_text())
    mesh = ("spot.obj", (PROJECT_MESHES / "spot.obj").read_bytes())
    params = {"transforms": file, "width": 64, "height": 48, "outputs": ["depth"]}
    r = client.post("/v1/render", data={"params": json.dumps(params)}, files={"mesh": mesh})
    assert r.status_code == 200, r.text
    results = r.json()["results"]
    assert len(results) == len(file["frames"]) == 4
    for res in results:
        assert 0.1 < res["meta"]["coverage"] < 0.5  # in view, whole
        assert res["meta"]["camera"]["intrinsics"]["fx"] == pytest.approx(520.0 * 64 / 640)
