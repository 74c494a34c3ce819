"""Camera maths: the pixel convention, intrinsics, look-at, near/far fitting."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from service.scene import camera as c


def _project(cam: c.Camera, p_world: np.ndarray) -> np.ndarray:
    clip = cam.proj @ cam.view @ np.append(p_world, 1.0)
    ndc = clip[:3] / clip[3]
    col = (ndc[0] + 1) / 2 * cam.width - 0.5
    row = (1 - ndc[1]) / 2 * cam.height - 0.5
    return np.array([row, col, ndc[2]])


def test_look_at_axes() -> None:
    m = c.look_at([0, 0, 5], [0, 0, 0], [0, 1, 0])
    assert np.allclose(m[:3, 2], [0, 0, 1])  # camera looks down -z, towards the target
    assert np.allclose(m[:3, 0], [1, 0, 0]) and np.allclose(m[:3, 1], [0, 1, 0])


@pytest.mark.parametrize(
    ("eye", "target", "up", "field"),
    [([1, 1, 1], [1, 1, 1], [0, 1, 0], "target"), ([0, 0, 1], [0, 0, 0], [0, 0, 2], "up")],
)
def test_degenerate_look_at(eye, target, up, field) -> None:
    with pytest.raises(c.CameraError) as e:
        c.look_at(eye, target, up)
    assert e.value.field == field


def test_pixel_centres_follow_the_convention() -> None:
    w, h = 40, 30
    pose = c.look_at([0, 0, 0], [0, 0, -1], [0, 1, 0])
    fx, fy, cx, cy = 50.0, 55.0, 18.0, 16.0  # off-centre principal point
    cam = c.build_camera(pose, w, h, (fx, fy, cx, cy), near=0.1, far=10)
    # A point on the ray through pixel (r, c) projects back onto that pixel's centre.
    rays = c.pixel_rays_camera(cam)
    for r, col in [(0, 0), (29, 39), (12, 7)]:
        p = rays[r, col] * 3.0
        got = _project(cam, p)
        assert np.allclose(got[:2], [r, col], atol=1e-9)
        # and the pinhole model in pixels: u = cx + fx x/(-z), v = cy - fy y/(-z), centres at +0.5
        u = cx + fx * p[0] / -p[2]
        v = cy - fy * p[1] / -p[2]
        assert np.allclose([v - 0.5, u - 0.5], [r, col], atol=1e-9)


def test_fov_gives_centred_square_pixels() -> None:
    fx, fy, cx, cy = c.intrinsics_from_fov(90.0, 200, 100)
    assert fx == fy == pytest.approx(50.0) and (cx, cy) == (100.0, 50.0)
    for bad in (0.0, 180.0, -5.0):
        with pytest.raises(c.CameraError):
            c.intrinsics_from_fov(bad, 10, 10)


def test_near_far_fitted_to_what_the_camera_sees() -> None:
    # A small quad at depth 5..6 in view, a huge one far behind the camera, one far off to the side.
    v = np.array(
        [
            [-1, -1, -5],
            [1, -1, -6],
            [0, 1, -5.5],  # visible
            [-1, -1, 100],
            [1, -1, 100],
            [0, 1, 100],  # behind
            [2000, 0, -900],
            [2001, 0, -900],
            [2000, 1, -900],
        ],  # outside the side planes
        dtype=np.float64,
    )
    f = np.arange(9).reshape(3, 3)
    pose = np.eye(4)
    cam = c.build_camera(pose, 64, 64, c.intrinsics_from_fov(60, 64, 64), v, f)
    assert cam.near_far_fitted and cam.visible
    assert 5 * 0.9 < cam.near < 5 and 6 < cam.far < 6 * 1.05


def test_nothing_visible_is_flagged_not_an_error() -> None:
    v = np.array([[0, 0, 5], [1, 0, 5], [0, 1, 5]], dtype=np.float64)  # behind the camera
    cam = c.build_camera(np.eye(4), 8, 8, c.intrinsics_from_fov(45, 8, 8), v, np.array([[0, 1, 2]]))
    assert not cam.visible and cam.near < cam.far


def test_pose_validation() -> None:
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(c.CameraError):
        c.validate_pose(bad)
    with pytest.raises(c.CameraError):
        c.validate_pose(np.full((4, 4), np.nan))


def _fit_reference(vertices, faces, view, scale, offset, orthographic=False):
    """fit_near_far written plainly: a (V,5) outcode table, a triangle out when all its corners share one."""
    v = vertices.astype(np.float64) @ view[:3, :3].T + view[:3, 3]
    d = -v[:, 2]
    w = np.ones_like(d) if orthographic else d
    xs = scale[0] * v[:, 0] + offset[0] * w
    ys = scale[1] * v[:, 1] + offset[1] * w
    out = np.stack([xs > w, xs < -w, ys > w, ys < -w, d <= 0], axis=1)
    keep = faces[~out[faces].all(axis=1).any(axis=1)]
    if keep.size == 0:
        return 0.1, 1.0, False
    dk = d[keep.ravel()]
    far = float(dk.max()) * c.FAR_MARGIN
    if far <= 0:
        return 0.1, 1.0, False
    near = float(dk.min()) * c.NEAR_MARGIN if dk.min() > 0 else far * c.MIN_NEAR_RATIO
    return max(near, far * c.MIN_NEAR_RATIO), far, True


def _corners(box: np.ndarray) -> np.ndarray:
    return np.array([[x, y, z] for x in box[:, 0] for y in box[:, 1] for z in box[:, 2]])


def test_near_far_fit_matches_its_plain_twin_from_any_camera() -> None:
    """The bit-packed outcodes give the plain version's near/far, inside, around and away from a mesh."""
    ring = trimesh.creation.torus(1.0, 0.3, major_sections=24, minor_sections=12)
    v, f = np.asarray(ring.vertices, np.float32), np.asarray(ring.faces, np.uint32)
    rng = np.random.default_rng(7)
    inside = 0
    for i in range(200):
        eye = rng.normal(size=3) * rng.uniform(0.1, 4.0)
        view = np.linalg.inv(c.look_at(eye, rng.normal(size=3) * 0.3, np.array([0.0, 1.0, 0.0])))
        scale, offset = c.ndc_scale_offset(*c.intrinsics_from_fov(rng.uniform(10, 120), 64, 48), 64, 48)
        ortho = i % 4 == 0
        want = _fit_reference(v, f, view, scale, offset, ortho)
        assert c.fit_near_far(v, f, view, scale, offset, ortho) == want
        assert c.fit_near_far(v, f, view, scale, offset, ortho, every_vertex_used=True) == want  # the torus's are
        box = np.stack([v.min(0), v.max(0)]).astype(np.float64)
        assert c.fit_near_far(v, f, view, scale, offset, ortho, True, box) == want  # inside its box's corners
        inside += not c.outcodes(
            *(view[:3, :3] @ _corners(box).T + view[:3, 3:4]) * [[1], [1], [-1]], scale, offset, ortho
        ).any()
    assert inside >= 10  # the box's fast path was taken


def test_every_vertex_used_is_what_the_faces_say() -> None:
    """A vertex no face uses must not bracket near/far: the geometry says so, and the fit then gathers. (Meshes
    loaded through service/scene/mesh.py lose such vertices; a Geometry built by hand may keep them.)"""
    from service.scene.geometry import Geometry

    def geometry(v: np.ndarray) -> Geometry:
        v = v.astype(np.float32)
        n = np.tile(np.float32([0, 0, 1]), (len(v), 1))
        return Geometry(v, n, np.array([[0, 1, 2]], np.uint32), np.stack([v.min(0), v.max(0)]), "t")

    tri = np.array([[0, 0, -2.0], [1, 0, -2.0], [0, 1, -2.0]])
    assert geometry(tri).every_vertex_used
    g = geometry(np.vstack([tri, [[0.1, 0.1, -50.0]]]))  # inside the frustum, far behind the triangle
    assert not g.every_vertex_used
    scale, offset = c.ndc_scale_offset(*c.intrinsics_from_fov(60, 64, 64), 64, 64)
    _, far, _ = c.fit_near_far(g.vertices, g.faces, np.eye(4), scale, offset, every_vertex_used=g.every_vertex_used)
    assert far == pytest.approx(2.0 * c.FAR_MARGIN)


def test_radius_reach_is_the_radius_over_the_views_height_at_the_mesh() -> None:
    """views.radius_reach: R over the view's height at the median depth of the mesh's vertices in the
    frustum (a 90-degree view at distance d spans 2d), over the orthographic height, 0 behind the camera;
    vertices outside the frustum do not count."""
    from service.scene.mesh import geometry_from_arrays
    from service.scene.views import CameraSpec, build, radius_reach

    def plane(z: float, half: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
        v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]], dtype=np.float32)
        return v, np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)

    near_v, near_f = plane(-2.0)
    far_v, far_f = plane(-50.0, 500.0)  # in view but its corners are all outside the frustum
    g = geometry_from_arrays(np.vstack([near_v, far_v]), np.vstack([near_f, far_f + 4]), mesh_id="reach")
    persp = build(CameraSpec.look_at((0, 0, 0), (0, 0, -1), fov_y_deg=90.0), g, 64, 64)
    assert radius_reach(persp, g, 0.4) == pytest.approx(0.4 / (2 * 2.0), rel=1e-6)
    ortho = build(CameraSpec.look_at((0, 0, 0), (0, 0, -1), projection="orthographic", ortho_height=8.0), g, 64, 32)
    assert radius_reach(ortho, g, 0.4) == pytest.approx(0.4 / 8.0, rel=1e-6)
    behind = build(CameraSpec.look_at((0, 0, -60), (0, 0, -70), fov_y_deg=90.0), g, 64, 64)
    assert radius_reach(behind, g, 0.4) == 0.0
