"""The NumPy twin of the GLSL packing: round trips within the quantisation steps."""

from __future__ import annotations

import numpy as np
import pytest

from service.render import packing
from service.scene import camera as cm
from tests.conftest import make_camera, render


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_depth_round_trip_within_one_step() -> None:
    far = 37.5
    d = np.random.default_rng(0).uniform(0, far / 1.02, 100_000)
    n = np.tile([0.0, 0.0, 1.0], (d.size, 1))
    back = packing.unpack_depth(packing.pack(n, d, far), far)
    assert np.abs(back - d).max() <= 0.5 * far / 65535 + 1e-12


def test_normal_round_trip_within_the_8_bit_step() -> None:
    rng = np.random.default_rng(1)
    n = _unit(rng.normal(size=(100_000, 3)))
    n[:, 2] = np.abs(n[:, 2])  # only camera-facing normals are representable
    tex = packing.pack(n, np.ones(len(n)), 2.0)
    # x, y each stored within half an 8-bit step of [-1, 1]; z follows from them.
    assert np.abs(tex[:, :2] / 255 * 2 - 1 - n[:, :2]).max() <= 1 / 255 + 1e-9
    back = packing.unpack_normal(tex)
    ang = np.degrees(np.arccos(np.clip((back * n).sum(1), -1, 1)))
    facing = n[:, 2] > 0.2  # away from the silhouette, where z is ill-conditioned in x, y
    assert np.percentile(ang[facing], 99) < 1.0 and ang[facing].max() < 2.0


def test_background_is_distinct_from_every_surface_depth() -> None:
    far = 1.0
    t = packing.pack(np.array([[0, 0, 1.0]]), np.array([far * 10]), far)  # beyond far clamps to 65534
    assert packing.unpack_code(t)[0] == 65534
    bg = packing.BACKGROUND_TEXEL[None]
    assert not packing.unpack_mask(bg)[0]
    assert packing.depth_image(bg)[0] == 65535


def test_position_reconstruction_matches_projection() -> None:
    w, h = 64, 48
    scale, offset = (1.7, 2.1), (0.05, -0.1)
    far = 10.0
    rng = np.random.default_rng(2)
    depth = rng.uniform(1, 9, (h, w))
    tex = packing.pack(np.tile([0, 0, 1.0], (h, w, 1)), depth, far)
    p = packing.reconstruct_positions(tex, far, scale, offset)
    # Projecting the rebuilt point lands on its own pixel centre.
    ndc_x = scale[0] * p[..., 0] / -p[..., 2] + offset[0]
    ndc_y = scale[1] * p[..., 1] / -p[..., 2] + offset[1]
    col = (ndc_x + 1) / 2 * w - 0.5
    row = (1 - ndc_y) / 2 * h - 0.5
    assert np.allclose(col, np.arange(w)[None, :], atol=1e-9)
    assert np.allclose(row, np.arange(h)[:, None], atol=1e-9)
    assert np.abs(-p[..., 2] - depth).max() <= 0.5 * far / 65535 + 1e-12


# -- the view-ray-relative normal encoding (normal_encoding "view") ----------------------------------------


def _facing_normals(to_eye: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random unit normals on the eye's side of each pixel's ray (what the G-buffer pass writes)."""
    n = _unit(rng.normal(size=to_eye.shape))
    return np.where(np.sum(n * to_eye, axis=-1, keepdims=True) < 0, -n, n)


def test_view_frame_is_the_minimal_rotation_onto_the_ray() -> None:
    rng = np.random.default_rng(3)
    to_eye = packing.pixel_to_eye(64, 48, (0.3, 0.4), (0.1, -0.05))  # fov ~ 150 degrees: steep rays
    assert to_eye[..., 2].min() > 0 and np.allclose(np.linalg.norm(to_eye, axis=-1), 1)
    f = packing.view_frame(to_eye)
    assert np.allclose(np.einsum("...ki,...kj->...ij", f, f), np.eye(3), atol=1e-12)  # orthonormal
    assert np.allclose(np.linalg.det(f), 1.0)  # a rotation
    assert np.allclose(f[..., :, 2], to_eye)  # third axis: the ray
    assert np.allclose(packing.view_frame(np.array([0.0, 0.0, 1.0])), np.eye(3))  # centre ray: camera frame
    # and it rotates about z x r: the axis perpendicular to both is left alone
    r = _unit(rng.normal(size=3) * [1, 1, 0.2] + [0, 0, 1])
    axis = _unit(np.cross([0, 0, 1.0], r))
    assert np.allclose(packing.view_frame(r) @ axis, axis)


def test_view_encoding_round_trips_every_normal_that_faces_the_eye() -> None:
    rng = np.random.default_rng(4)
    w, h = 200, 150
    to_eye = packing.pixel_to_eye(w, h, (0.5, 0.6), (0.0, 0.0))
    n = _facing_normals(to_eye, rng)
    assert (n[..., 2] < 0).mean() > 0.05  # many of them point away from the optical axis
    back = packing.unpack_normal_view(packing.pack_view(n, np.ones((h, w)), 2.0, to_eye), to_eye)
    ang = np.degrees(np.arccos(np.clip(np.sum(back * n, axis=-1), -1, 1)))
    local_z = np.sum(n * to_eye, axis=-1)
    facing = local_z > 0.2  # away from the ray's silhouette, where z is ill-conditioned in x, y
    assert np.percentile(ang[facing], 99) < 1.0 and ang[facing].max() < 2.0
    # the camera encoding mirrors the ones with n.z < 0: far off
    cam = packing.unpack_normal(packing.pack(n, np.ones((h, w)), 2.0))
    cam_ang = np.degrees(np.arccos(np.clip(np.sum(cam * n, axis=-1), -1, 1)))
    assert cam_ang[facing & (n[..., 2] < -0.2)].min() > 20.0
    # on the image centre's ray the two encodings write the same bytes
    centre = np.array([[0.0, 0.0, 1.0]])
    m = _facing_normals(np.repeat(centre, 1000, axis=0), rng)
    assert np.array_equal(
        packing.pack_view(m, np.ones(1000), 1.0, np.repeat(centre, 1000, axis=0)), packing.pack(m, np.ones(1000), 1.0)
    )


def test_normal_image_is_camera_space_under_either_encoding() -> None:
    rng = np.random.default_rng(5)
    w, h = 40, 30
    to_eye = packing.pixel_to_eye(w, h, (0.7, 0.9), (0.0, 0.0))
    n = _facing_normals(to_eye, rng)
    tex = packing.pack_view(n, np.full((h, w), 1.0), 2.0, to_eye)
    tex[0, 0] = packing.BACKGROUND_TEXEL
    img = packing.normal_image_view(tex, to_eye)
    rgb = img[..., :3].astype(np.float64) / 255 * 2 - 1
    ok = np.sum(n * to_eye, axis=-1) > 0.2
    ok[0, 0] = False
    assert np.degrees(np.arccos(np.clip(np.sum(_unit(rgb[ok]) * n[ok], axis=-1), -1, 1))).max() < 2.5
    assert img[0, 0].tolist() == [0, 0, 0, 0] and np.all(img[..., 3][ok] == 255)
    assert np.array_equal(packing.unpack_normal_encoded(tex, "view", to_eye), packing.unpack_normal_view(tex, to_eye))
    with pytest.raises(ValueError):
        packing.unpack_normal_encoded(tex, "view")
    with pytest.raises(ValueError):
        packing.unpack_normal_encoded(tex, "spherical")


@pytest.mark.parametrize("encoding", ["camera", "view"])
def test_glsl_packing_matches_the_numpy_twin(pipeline, encoding: str) -> None:
    """The G-buffer pass's bytes against the twin's, from each pixel's exact face normal (flat shading):
    the same up to the last bit of an 8-bit code, where float32 and float64 round either way."""
    from scipy import ndimage

    from service.render.raytrace import Tracer, camera_facing
    from service.scene.mesh import geometry_from_arrays
    from service.scene.samples import box, combine, quad, sphere

    # walls at the screen edges turned a little away from the optical axis (normals with n.z < 0), a ball
    parts = [
        box((6, 0.1, 6), (0, -0.05, 0)),
        quad((1.5, 0.0, -0.3), (0, 1.5, 0), (0.3, 0, -0.95)),
        quad((-1.5, 0.0, -0.3), (-0.3, 0, -0.95), (0, 1.5, 0)),
        sphere(0.4, (0.0, 0.4, -1.0), 2),
    ]
    flat = combine(parts, "twin", normals="flat")
    g = geometry_from_arrays(flat.vertices, flat.faces, normals="flat", mesh_id=f"twin-{encoding}")
    camera = make_camera(g, eye=(0.0, 1.0, 1.2), target=(0.0, 0.2, -1.0), fov=120.0, width=96, height=72)
    res = render(pipeline, g, camera, method="gtao", outputs=("ao", "normal"), normal_encoding=encoding)
    o, d = cm.pixel_rays_world(camera)
    _, tri, n = Tracer(g.vertices, g.faces).first_hit(o, d)
    tri = tri.reshape(72, 96)
    n_cam = (camera_facing(n.astype(np.float64), d) @ camera.view[:3, :3].T).reshape(72, 96, 3)
    # away from triangle edges, where GL and the ray may pick different faces
    inner = np.zeros(tri.shape, dtype=bool)
    for t in np.unique(tri[tri >= 0]):
        inner |= ndimage.binary_erosion(tri == t, iterations=1)
    to_eye = packing.pixel_to_eye(96, 72, camera.scale, camera.offset)
    depth = np.ones(tri.shape)
    twin = packing.pack(n_cam, depth, 2.0) if encoding == "camera" else packing.pack_view(n_cam, depth, 2.0, to_eye)
    diff = np.abs(twin[..., :2].astype(int) - res.gbuffer[..., :2].astype(int))[inner]
    behind = inner & (n_cam[..., 2] < -0.05)
    assert inner.sum() > 2000 and behind.sum() > 40
    assert diff.max() <= 1 and (diff == 0).mean() > 0.97  # measured: identical bytes
    assert (res.to_eye is not None) == (encoding == "view")
    # decoded: the view encoding keeps the normals that turn away from the optical axis, the camera one
    # mirrors them (z rebuilt >= 0)
    dec = packing.unpack_normal_encoded(res.gbuffer, encoding, res.to_eye)
    err = np.degrees(np.arccos(np.clip(np.sum(dec * n_cam, axis=-1), -1, 1)))[behind]
    assert (err.max() < 1.5) if encoding == "view" else (err.min() > 5.0)


@pytest.mark.parametrize("method", ["hemisphere", "hbao", "gtao"])
def test_glsl_view_decoding_agrees_with_the_camera_one_where_both_are_exact(pipeline, method: str) -> None:
    """The AO shaders decode view-encoded normals with packing.glsl's unpack_normal_view: on a view whose
    normals all have camera-space z > 0 (both encodings hold them, each to its own 8-bit rounding), the AO
    is the same to within what a normal a fraction of a degree off changes. A wrong decode (a transposed
    frame, a flipped axis) tilts normals by tens of degrees and fails this by far."""
    from service.scene.samples import box, combine

    g = combine([box((6, 0.1, 6), (0, -0.05, 0)), box((6, 3, 0.1), (0, 1.5, -2.05))], "decode")
    camera = make_camera(g, eye=(0.9, 1.3, 0.9), target=(-0.5, 0.3, -2.0), fov=55.0, width=96, height=96)
    a, b = (
        render(pipeline, g, camera, method=method, blur=False, outputs=("ao",), normal_encoding=enc).ao
        for enc in ("camera", "view")
    )
    d = np.abs(a.astype(int) - b.astype(int))
    # measured: mean 0.1-0.3 codes; the hemisphere's binary depth tests flip on a few pixels, one of its 16
    # samples 16 codes (the 99th percentile 15 since its jitter's pairing, methods.step_jitter; 12 before)
    assert d.mean() < 1.0 and np.percentile(d, 99) <= 16, (d.mean(), np.percentile(d, 99))


def test_octahedral_normals_in_two_16_bit_halves() -> None:
    """packing.oct_encode16 / oct_decode16 (rtao's traced surface, shaders/gbuffer.frag): every direction,
    the poles, axes and the lower hemisphere's folds included, back within 0.005 degrees."""
    rng = np.random.default_rng(11)
    n = rng.normal(size=(20000, 3))
    axes = np.vstack([np.eye(3), -np.eye(3), [[1, 1, 0], [-1, 0, -1], [0, -1, -1e-9]]])
    n = np.vstack([n, axes])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    back = packing.oct_decode16(packing.oct_encode16(n))
    angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", back, n), -1, 1)))
    assert np.allclose(np.linalg.norm(back, axis=1), 1) and angle.max() < 0.005
