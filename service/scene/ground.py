"""A ground plane under a mesh, as geometry: a finite quad, drawn and occluding (renders), or occluding only.

For AO a quad is as good as an infinite plane once it reaches the radius R beyond the mesh's footprint: a
point of the mesh is shaded only by geometry within R of it, and a point of the floor only by geometry above
it (the floor is flat). So the quad is centred under the mesh's bounding-box centre with a half-side of
max(2 x bounding radius, footprint radius + R): always enough for every AO of the mesh, and wide enough to
read as a floor in a framing view, while keeping the fitted far plane (and so the 16-bit depth step) close
to what the mesh alone would have. Beyond its edge a render shows background, not a horizon.

Renders (service.request) and bakes (issue 13) both use :func:`with_ground` or :func:`ground_quad`.
Default plane (``GroundSpec()``): +Y up, through the mesh's lowest point, as glTF and the project's world have it.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from service.scene.mesh import Geometry

UP = (0.0, 1.0, 0.0)


class GroundError(ValueError):
    """A plane that cannot be built; ``field`` names the spec's attribute (``normal``, ``point``)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class GroundSpec:
    """A plane through ``point`` (None: the mesh's lowest point along ``normal``) facing ``normal``;
    ``visible`` False: it shades the mesh but no output shows it."""

    point: tuple[float, float, float] | None = None
    normal: tuple[float, float, float] = UP
    visible: bool = True


def plane(geometry: Geometry, spec: GroundSpec) -> tuple[np.ndarray, np.ndarray]:
    """(point, unit normal) of the ground plane of ``geometry``."""
    n = np.asarray(spec.normal, dtype=np.float64)
    length = float(np.linalg.norm(n))
    if not np.isfinite(length) or length < 1e-12:
        raise GroundError("normal", "the ground's normal must be a non-zero, finite vector")
    n = n / length
    if spec.point is not None:
        p = np.asarray(spec.point, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise GroundError("point", "the ground's point must be three finite numbers")
        return p, n
    v = geometry.vertices.astype(np.float64)
    heights = v @ n
    lowest = float(heights.min())
    centre = (geometry.bounds[0] + geometry.bounds[1]) / 2
    # The bbox centre moved along n onto the plane under the lowest point.
    return centre + (lowest - float(centre @ n)) * n, n


def _basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (t, b) with t x b = n (Duff et al. 2017, branchless)."""
    s = 1.0 if n[2] >= 0 else -1.0
    a = -1.0 / (s + n[2])
    b = n[0] * n[1] * a
    t = np.array([1.0 + s * n[0] * n[0] * a, s * b, -s * n[0]])
    bt = np.array([b, s + n[1] * n[1] * a, -n[1]])
    return t, bt


def half_size(geometry: Geometry, point: np.ndarray, normal: np.ndarray, radius: float) -> float:
    """Half-side of the quad: max(2 x bounding radius, footprint + R) (see the module's docstring)."""
    v = geometry.vertices.astype(np.float64)
    lo, hi = geometry.bounds
    centre = (lo + hi) / 2
    foot = centre - float((centre - point) @ normal) * normal  # the centre projected onto the plane
    rel = v - foot
    in_plane = rel - np.outer(rel @ normal, normal)
    footprint = float(np.sqrt((in_plane**2).sum(axis=1).max())) if len(v) else 0.0
    bounding = max(float(np.linalg.norm(hi - lo)) / 2, 1e-12)
    return max(2.0 * bounding, footprint + float(radius))


def ground_quad(geometry: Geometry, spec: GroundSpec, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(4, 3) vertices, (2, 3) faces (indices 0..3, wound so (v1-v0) x (v2-v0) is the normal) and the unit
    normal of the ground quad under ``geometry`` for an AO radius ``radius``."""
    point, n = plane(geometry, spec)
    lo, hi = geometry.bounds
    centre = (lo + hi) / 2
    foot = centre - float((centre - point) @ n) * n
    s = half_size(geometry, point, n, radius)
    t, b = _basis(n)
    corners = np.array([foot + s * (-t - b), foot + s * (t - b), foot + s * (t + b), foot + s * (-t + b)])
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.uint32)
    return corners, faces, n


def ground_id(mesh_id: str, spec: GroundSpec, radius: float, quad: np.ndarray) -> str:
    h = hashlib.sha256(f"ground\0{mesh_id}\0{spec.visible}\0".encode())
    h.update(np.ascontiguousarray(quad, dtype=np.float64).tobytes())
    return h.hexdigest()


def with_ground(geometry: Geometry, spec: GroundSpec, radius: float) -> tuple[Geometry, int]:
    """The mesh and its ground as one Geometry (the quad's two faces last, its own normals kept) and the
    count of occluder-only faces at the end (2 when ``spec.visible`` is False, else 0)."""
    quad, faces, n = ground_quad(geometry, spec, radius)
    base = len(geometry.vertices)
    vertices = np.concatenate([geometry.vertices, quad.astype(np.float32)])
    normals = np.concatenate([geometry.normals, np.tile(n.astype(np.float32), (4, 1))])
    all_faces = np.concatenate([geometry.faces, faces + np.uint32(base)]).astype(np.uint32)
    for a in (vertices, normals, all_faces):
        a.setflags(write=False)
    bounds = np.stack([vertices.min(axis=0), vertices.max(axis=0)]).astype(np.float64)
    bounds.setflags(write=False)
    g = Geometry(
        vertices=vertices,
        normals=normals,
        faces=all_faces,
        bounds=bounds,
        mesh_id=ground_id(geometry.mesh_id, spec, radius, quad),
        solid_hint=geometry.solid,  # the ground's faces come after the mesh's
    )
    return g, 0 if spec.visible else len(faces)


def spec_from(point: Sequence[float] | None, normal: Sequence[float], visible: bool) -> GroundSpec:
    return GroundSpec(
        point=None if point is None else (float(point[0]), float(point[1]), float(point[2])),
        normal=(float(normal[0]), float(normal[1]), float(normal[2])),
        visible=bool(visible),
    )
