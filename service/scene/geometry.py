"""The render-ready mesh every layer below the request shares: :class:`Geometry` (positions, unit normals,
triangles, bounds, a content id) and :class:`MeshError`, the one exception mesh intake raises."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from service.scene import solid

FORMATS = ("obj", "ply", "stl", "off", "glb", "gltf")
NORMAL_MODES = ("auto", "smooth", "flat")


class MeshError(ValueError):
    """The client's mesh is unusable; the message says exactly why (format, limit, location)."""


@dataclass(frozen=True, eq=False, repr=False)
class Geometry:
    """Render-ready triangle mesh. Arrays are read-only so one instance can be shared by caches."""

    vertices: np.ndarray  # (V,3) float32, world space
    normals: np.ndarray  # (V,3) float32, unit length
    faces: np.ndarray  # (F,3) uint32 into vertices
    bounds: np.ndarray  # (2,3) float64 min/max of the vertices
    mesh_id: str  # sha256 hex of (format, normals mode, crease angle, raw bytes)
    # The solids, when already known: found as the mesh loads (mesh.py), or kept with a ground (ground.py).
    solid_hint: solid.Solid | None = None

    @property
    def triangles(self) -> int:
        return len(self.faces)

    @cached_property
    def solid(self) -> solid.Solid:
        """Which leading faces close solids, and how they are wound (scene/solid.py). Found once per mesh."""
        return self.solid_hint if self.solid_hint is not None else solid.find(self.vertices, self.faces)

    @cached_property
    def every_vertex_used(self) -> bool:
        """Whether every vertex is a corner of some face (what camera.fit_near_far may then skip). Once per
        mesh: 0.3 ms for the bunny's 69k faces."""
        used = np.zeros(len(self.vertices), dtype=bool)
        used[self.faces.ravel()] = True
        return bool(used.all())

    @property
    def diagonal(self) -> float:
        return float(np.linalg.norm(self.bounds[1] - self.bounds[0]))

    @property
    def nbytes(self) -> int:
        return int(self.vertices.nbytes + self.normals.nbytes + self.faces.nbytes + self.bounds.nbytes)

    def __repr__(self) -> str:
        return (
            f"Geometry(mesh_id={self.mesh_id[:12]}..., vertices={len(self.vertices)}, "
            f"triangles={self.triangles}, diagonal={self.diagonal:.4g})"
        )
