"""Camera specs (look-at, pose, orbit; fov or intrinsics) + geometry -> Cameras with fitted near/far.

Takes any objects with the schema's attribute names, so the scene layer does not import the HTTP layer.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.scene import camera as cam
from service.scene.mesh import Geometry

DEFAULT_FOV_Y_DEG = 45.0
DEFAULT_RADIUS_FRACTION = 0.1  # of the bounding-box diagonal


def default_radius(geometry: Geometry) -> float:
    return max(float(geometry.diagonal) * DEFAULT_RADIUS_FRACTION, 1e-30)


def camera_to_world(spec: Any) -> np.ndarray:
    if getattr(spec, "camera_to_world", None) is not None:
        return cam.validate_pose(np.asarray(spec.camera_to_world, dtype=np.float64))
    return cam.look_at(spec.eye, spec.target, spec.up)


def intrinsics(spec: Any, width: int, height: int) -> tuple[float, float, float, float]:
    intr = getattr(spec, "intrinsics", None)
    if intr is not None:
        return float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy)
    fov = spec.fov_y_deg if getattr(spec, "fov_y_deg", None) is not None else DEFAULT_FOV_Y_DEG
    return cam.intrinsics_from_fov(float(fov), width, height)


def guard_pixels(width: int, height: int, guard_band: float) -> tuple[int, int]:
    """Extra pixels on each side (rows, columns) for a guard band given as a fraction of the image."""
    return int(np.ceil(height * guard_band)), int(np.ceil(width * guard_band))


def build(
    spec: Any,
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
    fx, fy, cx, cy = intrinsics(spec, width, height)
    gy, gx = guard_pixels(width, height, guard_band)
    return cam.build_camera(
        camera_to_world(spec),
        width + 2 * gx,
        height + 2 * gy,
        (fx, fy, cx + gx, cy + gy),
        geometry.vertices,
        geometry.faces,
        near,
        far,
    )


def orbit_poses(
    geometry: Geometry, n: int, elevation_deg: float, fov_y_deg: float, distance: float | None = None
) -> list[np.ndarray]:
    """Views around the bounding sphere; the default distance fits the sphere in the vertical fov."""
    lo, hi = geometry.bounds
    center = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-12)
    if distance is None:
        distance = radius / np.sin(np.radians(fov_y_deg) / 2) * 1.05
    return cam.orbit_cameras(center, distance, n, elevation_deg)
