"""Camera specs (look-at, pose, OpenCV K + world-to-camera, orbit; fov, intrinsics or an orthographic
height) + geometry -> Cameras with fitted near/far.

:class:`CameraSpec` is the one typed description of a view: the request's camera forms, the CLI and the
benchmarks all build one, so the scene layer never sees the HTTP layer's models. Every form is turned into
OpenGL axes and this project's pixel convention here, once.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from service.scene import camera as cam
from service.scene.geometry import Geometry

DEFAULT_FOV_Y_DEG = 45.0
DEFAULT_RADIUS_FRACTION = 0.1  # of the bounding-box diagonal


def default_radius(geometry: Geometry) -> float:
    return max(float(geometry.diagonal) * DEFAULT_RADIUS_FRACTION, 1e-30)


# A view's depth of the mesh is read from about this many of its vertices (every k-th): 0.13 ms for the
# bunny, 4096 took 0.22 (of a 1.6 ms plan).
REACH_SAMPLE = 1024


def radius_reach(camera: cam.Camera, geometry: Geometry, radius: float) -> float:
    """How much of the view the AO radius spans: R over the view's height at the median depth of the mesh's
    vertices in the frustum (orthographic: over the view's height). Screen-space methods find occluders only
    within the image and its one depth layer, so their error grows with it (service/render/auto.py:
    SCREEN_REACH, with the measurements); 0 when no vertex lies in front of the camera."""
    sy = camera.scale[1]
    if camera.orthographic:  # the same height at every depth
        return float(radius * sy / 2)
    v = geometry.vertices[:: max(1, len(geometry.vertices) // REACH_SAMPLE)]
    x, y, z = np.ascontiguousarray(camera.view[:3, :3]) @ v.astype(np.float64).T + camera.view[:3, 3:4]
    d = -z
    inside = cam.outcodes(x, y, d, camera.scale, camera.offset, False) == 0
    depths = d[inside] if inside.any() else d[d > 0]
    if depths.size == 0:
        return 0.0
    return float(radius * sy / (2 * np.median(depths)))


Vec3 = tuple[float, float, float]
Intrinsics = tuple[float, float, float, float]  # fx, fy, cx, cy in pixels (service.scene.camera's convention)
Convention = Literal["opengl", "opencv"]
Projection = Literal["perspective", "orthographic"]


@dataclass(frozen=True)
class CameraSpec:
    """One view: where the camera is (look-at: eye, target, up; a camera-to-world pose; or a world-to-camera
    view matrix, all in OpenGL axes once built) and its lens (vertical fov, or pinhole intrinsics; neither:
    DEFAULT_FOV_Y_DEG; or, orthographic, the world height the image spans). Build with :meth:`look_at`,
    :meth:`pose` or :meth:`opencv`."""

    eye: Vec3 | None = None
    target: Vec3 | None = None
    up: Vec3 = (0.0, 1.0, 0.0)
    camera_to_world: np.ndarray | None = None
    world_to_camera: np.ndarray | None = None  # OpenGL axes (the OpenCV form, its y and z rows negated)
    fov_y_deg: float | None = None
    intrinsics: Intrinsics | None = None
    projection: Projection = "perspective"
    ortho_height: float | None = None  # orthographic: world units the image's height spans
    # The image size the intrinsics were given for, when a view brings its own (transforms.json frames);
    # None: the request's width and height.
    size: tuple[int, int] | None = None

    @classmethod
    def look_at(
        cls,
        eye: Sequence[float],
        target: Sequence[float],
        up: Sequence[float] = (0.0, 1.0, 0.0),
        fov_y_deg: float | None = None,
        intrinsics: Intrinsics | None = None,
        projection: Projection = "perspective",
        ortho_height: float | None = None,
    ) -> CameraSpec:
        return cls(
            eye=_vec3(eye),
            target=_vec3(target),
            up=_vec3(up),
            fov_y_deg=fov_y_deg,
            intrinsics=intrinsics,
            projection=projection,
            ortho_height=ortho_height,
        )

    @classmethod
    def pose(
        cls,
        camera_to_world: np.ndarray | Sequence[Sequence[float]],
        fov_y_deg: float | None = None,
        intrinsics: Intrinsics | None = None,
        convention: Convention = "opengl",
        projection: Projection = "perspective",
        ortho_height: float | None = None,
        size: tuple[int, int] | None = None,
    ) -> CameraSpec:
        """``convention`` "opencv": the pose's camera axes are x right, y down, z forward (COLMAP's)."""
        c2w = np.asarray(camera_to_world, dtype=np.float64)
        if convention == "opencv" and c2w.shape == (4, 4):
            c2w = c2w @ cam.CV_TO_GL  # negates the y and z columns: exact
        return cls(
            camera_to_world=c2w,
            fov_y_deg=fov_y_deg,
            intrinsics=intrinsics,
            projection=projection,
            ortho_height=ortho_height,
            size=size,
        )

    @classmethod
    def opencv(cls, k: np.ndarray | Sequence[Sequence[float]], world_to_camera: np.ndarray | Sequence) -> CameraSpec:
        """OpenCV / COLMAP: K (3x3, pixel centres at integer coordinates) and world-to-camera (x right, y down,
        z forward). CameraError names ``K`` or ``world_to_camera``."""
        return cls(
            world_to_camera=cam.opencv_to_gl(np.asarray(world_to_camera, dtype=np.float64)),
            intrinsics=cam.opencv_intrinsics(np.asarray(k, dtype=np.float64)),
        )

    @property
    def orthographic(self) -> bool:
        return self.projection == "orthographic"

    def to_world(self) -> np.ndarray:
        """The validated camera-to-world matrix (CameraError names the spec's field at fault)."""
        if self.world_to_camera is not None:
            return np.linalg.inv(cam.validate_world_to_camera(self.world_to_camera))
        if self.camera_to_world is not None:
            return cam.validate_pose(self.camera_to_world)
        if self.eye is None or self.target is None:
            raise cam.CameraError("eye", "a look-at camera needs eye and target")
        return cam.look_at(self.eye, self.target, self.up)

    def view(self) -> np.ndarray:
        """World -> camera (OpenGL axes). A given view matrix is used as it is, not inverted twice."""
        if self.world_to_camera is not None:
            return cam.validate_world_to_camera(self.world_to_camera)
        return np.linalg.inv(self.to_world())

    def lens(self, width: int, height: int) -> Intrinsics:
        """fx, fy, cx, cy for a width x height image (orthographic: pixels per world unit, centred)."""
        if self.orthographic:
            if self.fov_y_deg is not None or self.intrinsics is not None:
                raise cam.CameraError(
                    "projection", "an orthographic camera takes ortho_height, not a fov or intrinsics"
                )
            if self.ortho_height is None:
                raise cam.CameraError("ortho_height", "an orthographic camera needs ortho_height (world units)")
            return cam.ortho_intrinsics(float(self.ortho_height), width, height)
        if self.ortho_height is not None:
            raise cam.CameraError("ortho_height", 'ortho_height applies to "projection": "orthographic" only')
        if self.intrinsics is not None:
            fx, fy, cx, cy = (float(x) for x in self.intrinsics)
            if self.size is not None and self.size != (width, height):
                # The same view at another resolution: the lens scaled with the image (per axis).
                sx, sy = width / self.size[0], height / self.size[1]
                fx, fy, cx, cy = fx * sx, fy * sy, cx * sx, cy * sy
            return fx, fy, cx, cy
        fov = self.fov_y_deg if self.fov_y_deg is not None else DEFAULT_FOV_Y_DEG
        return cam.intrinsics_from_fov(float(fov), width, height)


def _vec3(v: Sequence[float]) -> Vec3:
    x, y, z = (float(c) for c in v)
    return x, y, z


def guard_pixels(width: int, height: int, guard_band: float) -> tuple[int, int]:
    """Extra pixels on each side (rows, columns) for a guard band given as a fraction of the image."""
    return int(np.ceil(height * guard_band)), int(np.ceil(width * guard_band))


def build(
    spec: CameraSpec,
    geometry: Geometry,
    width: int,
    height: int,
    near: float | None = None,
    far: float | None = None,
    guard_band: float = 0.0,
) -> cam.Camera:
    """The camera of a view. A guard band widens the frustum by whole pixels on every side (same focal
    length, same rays through the visible pixels) so occluders just outside the frame are seen; the
    outputs are its centre crop."""
    fx, fy, cx, cy = spec.lens(width, height)
    gy, gx = guard_pixels(width, height, guard_band)
    return cam.build_camera(
        None,
        width + 2 * gx,
        height + 2 * gy,
        (fx, fy, cx + gx, cy + gy),
        geometry.vertices,
        geometry.faces,
        near,
        far,
        orthographic=spec.orthographic,
        view=spec.view(),
        every_vertex_used=geometry.every_vertex_used,
        bounds=geometry.bounds,
    )


def _bounding_sphere(geometry: Geometry) -> tuple[np.ndarray, float]:
    lo, hi = geometry.bounds
    return (lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2, 1e-12)


def _fit_distance(radius: float, fov_deg: float) -> float:
    """From a sphere's centre: where a cone of ``fov_deg`` holds the sphere, with a 5% margin."""
    return radius / np.sin(np.radians(fov_deg) / 2) * 1.05


def orbit_poses(
    geometry: Geometry,
    n: int,
    elevation_deg: float,
    fov_y_deg: float,
    distance: float | None = None,
    up: Vec3 = cam.Y_UP,
) -> list[np.ndarray]:
    """Views around the bounding sphere, turning about ``up``; the default distance fits the sphere in the
    vertical fov. A CameraError names ``fov_y_deg`` or ``distance`` where the camera would stand out of reach
    of floats, ``up`` for a zero vector."""
    center, radius = _bounding_sphere(geometry)
    field = "distance" if distance is not None else "fov_y_deg"
    if distance is None:
        with np.errstate(divide="ignore", over="ignore"):
            distance = _fit_distance(radius, fov_y_deg)
    eye_far = float(np.abs(center).max()) + float(distance)
    # An infinite or overflowing eye has no look-at (a fov of 5e-324 did: a 500 before); 1e30 keeps the
    # camera's own float maths finite and is far past any real view (1e25 still renders, a dot).
    if not np.isfinite(eye_far) or eye_far > 1e30:
        if field == "fov_y_deg":
            msg = f"a fov_y_deg of {fov_y_deg:g} frames the mesh from {distance:.3g} away: too far to render; widen it"
        else:
            msg = f"distance {distance:.3g} is too far to render (at most 1e30 from the origin); bring it closer"
        raise cam.CameraError(field, msg)
    return cam.orbit_cameras(center, distance, n, elevation_deg, up)


# The view of a mesh whose request names no camera: from the front (+z, glTF's, for Y up; -y for Z up:
# camera.up_frame), turned towards the right (+x) and a little above, the whole mesh in frame, so that a first
# request with a file needs no camera and shows both the mesh's front and one side.
FRAMING_AZIMUTH_DEG = 30.0
FRAMING_ELEVATION_DEG = 20.0
FRAMING_MARGIN = 1.05  # the mesh's extent in the image at most 1/1.05 of the frame's, each way


def framing(
    geometry: Geometry, width: int, height: int, fov_y_deg: float = DEFAULT_FOV_Y_DEG, up: Vec3 = cam.Y_UP
) -> CameraSpec:
    """A look-at that frames the mesh in a ``width`` x ``height`` image, ``up`` up in the image: seen from the
    framing's direction, as close as its vertices all fit in both fields of view with FRAMING_MARGIN, and
    shifted across the view so their extents are centred. Framing the bounding sphere instead (what it did)
    left the bunny 20% of a 256² frame and Spot 16%; their vertices give them 46% and 31%."""
    center, radius = _bounding_sphere(geometry)
    half_y = np.radians(fov_y_deg) / 2
    tan_y = float(np.tan(half_y))
    tan_x = tan_y * width / max(height, 1)
    eye = cam.orbit_eye(center, 1.0, np.radians(FRAMING_AZIMUTH_DEG), np.radians(FRAMING_ELEVATION_DEG), up)
    back = (eye - center) / np.linalg.norm(eye - center)  # from the centre towards the camera
    # columns: right, up, back; contiguous, or NumPy hands the (N,3) @ (3,3) to OpenBLAS's threaded path
    # (30-50 ms where it took 0.3 on a busy host: docs/performance.md, rays at Embree's rate)
    basis = np.ascontiguousarray(cam.look_at(eye, center, np.asarray(up, dtype=np.float64))[:3, :3])
    used = geometry.vertices if geometry.every_vertex_used else geometry.vertices[np.unique(geometry.faces)]
    rel = (np.asarray(used, dtype=np.float64) - center) @ basis  # (x right, y up, z towards the camera)
    x, y, z = rel[:, 0], rel[:, 1], rel[:, 2]
    # A camera at distance d behind a target shifted by s across the view holds a vertex when
    # margin |x - s| <= tan (d - z): d >= z + margin |x - s| / tan, linear in d and s on each side; the
    # least d over s is the mean of the two sides' bounds, at the s that balances them (each axis alone).
    shift, dist = [], []
    for coord, tan in ((x, tan_x), (y, tan_y)):
        k = FRAMING_MARGIN / tan
        hi, lo = float(np.max(z + k * coord)), float(np.max(z - k * coord))
        shift.append((hi - lo) / (2 * k))
        dist.append((hi + lo) / 2)
    # Every vertex in front of the eye, by a tenth of the bounding radius at least: a mesh that is thin
    # across the view (a needle pointing at the camera) would otherwise put the eye on its tip, and the depth
    # range's near plane with it. Where the silhouette decides (any mesh of some width) this never binds.
    distance = max(*dist, float(z.max()) + 0.1 * radius)
    target = center + shift[0] * basis[:, 0] + shift[1] * basis[:, 1]
    return CameraSpec.look_at(target + distance * back, target, up, fov_y_deg=fov_y_deg)
