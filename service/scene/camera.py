"""Camera maths: look-at / pose / intrinsics -> view and projection matrices, near/far fitted to what the
camera sees, and the pixel convention.

Conventions (also in the README):
- World right-handed. Camera space is OpenGL's: x right, y up, looking down -z.
- Pixel (r, c): row 0 at the top, sampled at its centre: NDC x = (c+0.5)/W*2-1, y = 1-(r+0.5)/H*2.
- Intrinsics fx, fy, cx, cy are in pixels with the same convention: column c's centre is at u = c + 0.5,
  so a centred principal point is cx = W/2, cy = H/2. u = cx + fx * x/(-z), v = cy - fy * y/(-z).
- Orthographic cameras use the same four numbers with fx, fy in pixels per world unit and no division:
  u = cx + fx * x, v = cy - fy * y (:func:`ortho_intrinsics`). So NDC = scale * xy / w + offset with
  w = -z (perspective) or 1 (orthographic), and everything built on scale/offset (guard band, fitting,
  reprojection in the shaders) serves both.
- OpenCV / COLMAP cameras (x right, y down, z forward; pixel centres at integer coordinates) convert with
  :func:`opencv_to_gl`: flip camera y and z, and add 0.5 to cx, cy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


class CameraError(ValueError):
    """A camera that cannot be built; ``field`` names the offending attribute of the camera spec
    (``up``, ``camera_to_world``, ...) or ``near``/``far`` of the view."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class Camera:
    """Everything a pass needs: plain arrays, picklable, no GL."""

    view: np.ndarray  # (4,4) world -> camera
    proj: np.ndarray  # (4,4) camera -> clip, OpenGL conventions
    width: int
    height: int
    near: float
    far: float
    # NDC = scale * xy/(-z) + offset: the two numbers that reprojection and frustum rays need.
    scale: tuple[float, float]
    offset: tuple[float, float]
    near_far_fitted: bool = False
    visible: bool = True  # False when no triangle of the mesh lies in the frustum
    orthographic: bool = False  # parallel rays along -z: NDC = scale * xy + offset, no division by depth

    @property
    def camera_to_world(self) -> np.ndarray:
        return np.linalg.inv(self.view)

    @property
    def eye(self) -> np.ndarray:
        return self.camera_to_world[:3, 3]


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Camera-to-world matrix of a camera at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    forward = target - eye
    dist = np.linalg.norm(forward)
    if not np.isfinite(dist) or dist < 1e-12 * max(1.0, np.abs(eye).max()):
        raise CameraError("target", "eye and target coincide: the view direction is undefined")
    forward /= dist
    up_len = np.linalg.norm(up)
    if not np.isfinite(up_len) or up_len == 0:
        raise CameraError("up", "up must be a non-zero vector")
    right = np.cross(forward, up / up_len)
    if np.linalg.norm(right) < 1e-6:
        raise CameraError("up", "up is parallel to the view direction")
    right /= np.linalg.norm(right)
    true_up = np.cross(right, forward)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, true_up, -forward, eye
    return m


def validate_pose(camera_to_world: np.ndarray) -> np.ndarray:
    m = np.asarray(camera_to_world, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise CameraError("camera_to_world", "must be a finite 4x4 matrix")
    if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-6):
        raise CameraError("camera_to_world", "last row must be [0, 0, 0, 1]")
    r = m[:3, :3]
    # Rigid pose only: a scaled or sheared basis would silently distort depth and normals.
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0:
        raise CameraError("camera_to_world", "rotation part must be orthonormal and right-handed")
    return m


# Camera-space y and z flip between OpenCV's axes (y down, z forward) and OpenGL's (y up, looking down -z).
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def validate_world_to_camera(world_to_camera: np.ndarray, field: str = "world_to_camera") -> np.ndarray:
    """A rigid 4x4 world-to-camera matrix (its rotation is the transpose of the pose's, so the same checks)."""
    try:
        return validate_pose(world_to_camera)
    except CameraError as exc:
        raise CameraError(field, str(exc)) from None


def opencv_intrinsics(k: np.ndarray) -> tuple[float, float, float, float]:
    """fx, fy, cx, cy in this module's convention from an OpenCV 3x3 camera matrix K (no skew). OpenCV puts
    pixel centres at integer coordinates, this module at +0.5: cx = K[0,2] + 0.5, cy = K[1,2] + 0.5; and its
    v grows downwards with y down, as this module's v does with y up (v = cy - fy * y/(-z))."""
    k = np.asarray(k, dtype=np.float64)
    if k.shape != (3, 3) or not np.all(np.isfinite(k)):
        raise CameraError("K", f"must be a finite 3x3 matrix, got shape {'x'.join(map(str, k.shape))}")
    if not np.allclose(k[2], [0.0, 0.0, 1.0], atol=1e-9) or k[1, 0] != 0.0:
        raise CameraError("K", "must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
    if abs(k[0, 1]) > 1e-9 * max(abs(k[0, 0]), 1.0):
        raise CameraError("K", "skew (K[0][1]) is not supported: it must be 0")
    if not (k[0, 0] > 0 and k[1, 1] > 0):
        raise CameraError("K", "fx (K[0][0]) and fy (K[1][1]) must be positive")
    return float(k[0, 0]), float(k[1, 1]), float(k[0, 2]) + 0.5, float(k[1, 2]) + 0.5


def opencv_to_gl(world_to_camera_cv: np.ndarray) -> np.ndarray:
    """OpenGL-axes view matrix (world -> camera) of an OpenCV world-to-camera matrix: its camera y and z
    rows negated (exact in floating point, so the same view given either way renders the same bytes)."""
    return CV_TO_GL @ validate_world_to_camera(world_to_camera_cv)


def intrinsics_from_fov(fov_y_deg: float, width: int, height: int) -> tuple[float, float, float, float]:
    if not (0.0 < fov_y_deg < 180.0):
        raise CameraError("fov_y_deg", "fov_y_deg must be strictly between 0 and 180")
    fy = 0.5 * height / np.tan(np.radians(fov_y_deg) / 2)
    return float(fy), float(fy), width / 2.0, height / 2.0


def ortho_intrinsics(ortho_height: float, width: int, height: int) -> tuple[float, float, float, float]:
    """Orthographic "intrinsics": pixels per world unit (square pixels) and a centred principal point."""
    if not (np.isfinite(ortho_height) and ortho_height > 0):
        raise CameraError("ortho_height", "ortho_height must be a positive, finite number of world units")
    f = height / float(ortho_height)
    return f, f, width / 2.0, height / 2.0


def ndc_scale_offset(
    fx: float, fy: float, cx: float, cy: float, width: int, height: int
) -> tuple[tuple[float, float], tuple[float, float]]:
    scale = (2.0 * fx / width, 2.0 * fy / height)
    offset = (2.0 * cx / width - 1.0, 1.0 - 2.0 * cy / height)
    return scale, offset


def projection(
    scale: tuple[float, float], offset: tuple[float, float], near: float, far: float, orthographic: bool = False
) -> np.ndarray:
    """OpenGL projection whose x/y reproduce NDC = scale * xy/(-z) + offset exactly (orthographic:
    NDC = scale * xy + offset; z maps near..far linearly to -1..1)."""
    p = np.zeros((4, 4))
    if orthographic:
        p[0, 0], p[0, 3] = scale[0], offset[0]
        p[1, 1], p[1, 3] = scale[1], offset[1]
        p[2, 2] = -2.0 / (far - near)
        p[2, 3] = -(far + near) / (far - near)
        p[3, 3] = 1.0
        return p
    p[0, 0], p[0, 2] = scale[0], -offset[0]
    p[1, 1], p[1, 2] = scale[1], -offset[1]
    p[2, 2] = -(far + near) / (far - near)
    p[2, 3] = -2.0 * far * near / (far - near)
    p[3, 2] = -1.0
    return p


# far gets a small margin so the farthest surface quantises below the background code 65535.
FAR_MARGIN = 1.02
NEAR_MARGIN = 0.98
# near/far ratio kept within what a 24-bit hardware depth buffer resolves well.
MIN_NEAR_RATIO = 1e-4


def outcodes(
    x: np.ndarray, y: np.ndarray, d: np.ndarray, scale: tuple[float, float], offset: tuple[float, float], ortho: bool
) -> np.ndarray:
    """One bit per frustum plane a camera-space point lies beyond (0: inside), d = -z."""
    # Side planes as linear tests in camera space: |scale*x + offset*w| <= w  <=>  inside in x, with
    # w = d (perspective) or 1 (orthographic: the box's sides are parallel).
    w = np.ones_like(d) if ortho else d
    sx, sy = scale
    ox, oy = offset
    xs = sx * x + ox * w
    ys = sy * y + oy * w
    # Outcodes as one bit per plane (a (V,5) boolean array and all/any over it took 22 ms of the bunny's
    # 69k faces, on the server's event loop for every view; bits: 4.5 ms, the same answers).
    bit = np.uint8
    return (
        (xs > w).view(bit)
        | ((xs < -w).view(bit) << 1)
        | ((ys > w).view(bit) << 2)
        | ((ys < -w).view(bit) << 3)
        | ((d <= 0).view(bit) << 4)
    )


def fit_near_far(
    vertices: np.ndarray,
    faces: np.ndarray,
    view: np.ndarray,
    scale: tuple[float, float],
    offset: tuple[float, float],
    orthographic: bool = False,
    every_vertex_used: bool = False,
    bounds: np.ndarray | None = None,
) -> tuple[float, float, bool]:
    """Near/far bracketing every triangle not wholly outside one side of the view frustum.

    A triangle is culled only when all its corners lie beyond the same side plane (or behind the camera),
    so the result is conservative for large triangles crossing the frustum and tight for the usual case.
    An orthographic camera sees, like a perspective one, only what lies in front of its plane (d > 0).
    ``every_vertex_used``: every vertex is a corner of some face (Geometry.every_vertex_used), so when the
    whole mesh is inside the frustum the vertices' depths are the faces' (the same floats, without gathering
    3 per face: 1.2 of the bunny's 3 ms a view on the server). ``bounds``: the vertices' (2, 3) min and max;
    when the box's 8 corners lie inside the frustum (it is convex), so does every vertex, and only their
    depths are needed (the bunny framed whole: 0.43 -> 0.2 ms). Returns (near, far, visible).
    """
    box_inside = False
    if bounds is not None:
        corners = np.array([[bounds[i, 0], bounds[j, 1], bounds[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        cx, cy, cz = view[:3, :3] @ corners.T + view[:3, 3:4]
        box_inside = not outcodes(cx, cy, -cz, scale, offset, orthographic).any()
    # Camera-space x, y, z as rows: (3, 3) @ (3, V) is one GEMM of long rows, 0.16-0.2 ms for the bunny's
    # 35k vertices against 0.6 for (V, 3) @ (3, 3), and the tests below then read contiguous rows. (A
    # strided rotation sent NumPy to OpenBLAS's threaded path: 30-50 ms for 65k points on busy cores.)
    # The box inside skips the vertices' outcodes alone: z is the same product's either way (z alone, as a
    # (1, 3) product, is 0.1 ms cheaper but rounds differently in the last bit).
    x, y, z = np.ascontiguousarray(view[:3, :3]) @ vertices.astype(np.float64).T + view[:3, 3:4]
    d = -z
    code = None if box_inside else outcodes(x, y, d, scale, offset, orthographic)
    if code is not None and code.any():
        c = code[faces]
        tri_out = (c[:, 0] & c[:, 1] & c[:, 2]) != 0  # every corner beyond one common plane
        keep = faces[~tri_out]
        if keep.size == 0:
            return 0.1, 1.0, False
        return _bracket(d[keep.ravel()])
    # the whole mesh is inside the frustum
    return _bracket(d if every_vertex_used else d[faces.ravel()])


def _bracket(dk: np.ndarray) -> tuple[float, float, bool]:
    """(near, far, visible) about the depths of the corners of the triangles in view."""
    far = float(dk.max()) * FAR_MARGIN
    if far <= 0:
        return 0.1, 1.0, False
    # Depth is linear over a triangle, so its nearest point is a corner, unless the triangle crosses the
    # camera plane: then visible points come arbitrarily close and near drops to the floor ratio.
    near = float(dk.min()) * NEAR_MARGIN if dk.min() > 0 else far * MIN_NEAR_RATIO
    near = max(near, far * MIN_NEAR_RATIO)
    return near, far, True


def build_camera(
    camera_to_world: np.ndarray | None,
    width: int,
    height: int,
    intrinsics: tuple[float, float, float, float],
    vertices: np.ndarray | None = None,
    faces: np.ndarray | None = None,
    near: float | None = None,
    far: float | None = None,
    *,
    orthographic: bool = False,
    view: np.ndarray | None = None,
    every_vertex_used: bool = False,
    bounds: np.ndarray | None = None,
) -> Camera:
    """Assemble a Camera; near/far not given are fitted to the visible part of the mesh. ``view``
    (world -> camera, OpenGL axes) may be given instead of ``camera_to_world``; ``intrinsics`` of an
    orthographic camera are :func:`ortho_intrinsics`."""
    fx, fy, cx, cy = intrinsics
    if not all(np.isfinite([fx, fy, cx, cy])) or fx <= 0 or fy <= 0:
        raise CameraError("intrinsics", "fx and fy must be positive and all intrinsics finite")
    if view is None:
        if camera_to_world is None:
            raise CameraError("camera_to_world", "a camera needs a pose or a view matrix")
        view = np.linalg.inv(camera_to_world)
    scale, offset = ndc_scale_offset(fx, fy, cx, cy, width, height)
    fitted = near is None or far is None
    visible = True
    if fitted:
        if vertices is None or faces is None:
            raise CameraError("near", "near and far are required when there is no mesh to fit them to")
        fit_n, fit_f, visible = fit_near_far(
            vertices, faces, view, scale, offset, orthographic, every_vertex_used, bounds
        )
        if far is None:
            far = max(fit_f, near * 2) if near is not None else fit_f
        if near is None:
            near = fit_n if fit_n < far else far * MIN_NEAR_RATIO  # a given far nearer than the mesh
    assert near is not None and far is not None
    if not (np.isfinite(near) and np.isfinite(far)) or near <= 0:
        raise CameraError("near", "near must be positive and finite")
    if near >= far:
        raise CameraError("far", f"far ({far:g}) must be greater than near ({near:g})")
    return Camera(
        view=view,
        proj=projection(scale, offset, near, far, orthographic),
        width=width,
        height=height,
        near=float(near),
        far=float(far),
        scale=scale,
        offset=offset,
        near_far_fitted=fitted,
        visible=visible,
        orthographic=orthographic,
    )


def pixel_ndc(width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """NDC of every pixel centre, (H, W) each, row 0 at the top."""
    c = (np.arange(width) + 0.5) / width * 2 - 1
    r = 1 - (np.arange(height) + 0.5) / height * 2
    return np.meshgrid(c, r)


def pixel_rays_camera(cam: Camera) -> np.ndarray:
    """(H, W, 3) camera-space ray per pixel centre with z = -1 (so position = ray * depth). Orthographic:
    (x, y, -1) is the pixel's point at depth 1, and position = (x, y, -depth)."""
    nx, ny = pixel_ndc(cam.width, cam.height)
    x = (nx - cam.offset[0]) / cam.scale[0]
    y = (ny - cam.offset[1]) / cam.scale[1]
    return np.stack([x, y, -np.ones_like(x)], axis=-1)


def pixel_rays_world(cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """World-space origins and unit directions of the ray through every pixel centre, (H*W, 3) each.
    Perspective: from the eye; orthographic: from the pixel's point on the camera plane, along -z."""
    rays = pixel_rays_camera(cam).reshape(-1, 3)
    c2w = cam.camera_to_world
    rot_t = np.ascontiguousarray(c2w[:3, :3].T)  # contiguous: see fit_near_far
    if cam.orthographic:
        origins = np.column_stack([rays[:, :2], np.zeros(len(rays))]) @ rot_t + c2w[:3, 3]
        dirs = np.broadcast_to(-c2w[:3, 2] / np.linalg.norm(c2w[:3, 2]), origins.shape).copy()
        return origins, dirs
    dirs = rays @ rot_t
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = np.broadcast_to(c2w[:3, 3], dirs.shape).copy()
    return origins, dirs


Y_UP = (0.0, 1.0, 0.0)


def up_frame(up: Sequence[float] = Y_UP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(right, up, front) unit axes of a world whose up is ``up``: front is +z made square to up (glTF's front
    for Y up), or, where up is within 26 degrees of +-z (Z-up files: STL, Blender), -y (+y for -z): Blender's
    front view. right = up x front, so Y up gives exactly x, y, z. A CameraError names ``up`` for a zero or
    non-finite vector."""
    u = np.asarray(up, dtype=np.float64)
    length = float(np.linalg.norm(u))
    if u.shape != (3,) or not np.isfinite(length) or length == 0:
        raise CameraError("up", "up must be a non-zero, finite vector [x, y, z]")
    u = u / length
    f0 = np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([0.0, -np.sign(u[2]), 0.0])
    front = f0 - (f0 @ u) * u
    front /= np.linalg.norm(front)
    return np.cross(u, front), u, front


def orbit_eye(
    center: np.ndarray, distance: float, azimuth: float, elevation: float, up: Sequence[float] = Y_UP
) -> np.ndarray:
    """Where a camera ``distance`` from ``center`` stands at an azimuth (radians, 0 at the front, towards the
    right) and an elevation (radians above the horizon) of the world whose up is ``up`` (:func:`up_frame`;
    Y up: 0 on +z, towards +x)."""
    right, u, front = up_frame(up)
    ce = np.cos(elevation)
    offset = ce * np.sin(azimuth) * right + np.sin(elevation) * u + ce * np.cos(azimuth) * front
    return np.asarray(center, dtype=np.float64) + distance * offset


def orbit_cameras(
    center: np.ndarray, distance: float, n: int, elevation_deg: float, up: Sequence[float] = Y_UP
) -> list[np.ndarray]:
    """``n`` camera-to-world matrices evenly spaced around ``center`` at an elevation, turning about ``up``."""
    center = np.asarray(center, dtype=np.float64)
    el = np.radians(elevation_deg)
    return [look_at(orbit_eye(center, distance, 2 * np.pi * i / n, el, up), center, up) for i in range(n)]
