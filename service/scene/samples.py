"""Built-in procedural scenes: a first request needs no file, and tests and benchmarks share them.

Each sample is geometry plus a camera and radius that suit it. Names are a fixed enum: no parameter of
a request ever reaches the file system.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from functools import cache

import numpy as np
import trimesh

from service.scene.mesh import Geometry, geometry_from_arrays


class SampleName(StrEnum):
    still_life = "still-life"
    cornell_box = "cornell-box"
    stairs = "stairs"
    crease = "crease"


DEFAULT_SAMPLE = SampleName.still_life


@dataclass(frozen=True)
class SampleScene:
    name: str
    geometry: Geometry
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fov_y_deg: float
    radius: float


def box(size: tuple[float, float, float], center: tuple[float, float, float]) -> trimesh.Trimesh:
    b = trimesh.creation.box(extents=size)
    b.apply_translation(center)
    return b


def sphere(radius: float, center: tuple[float, float, float], subdivisions: int = 4) -> trimesh.Trimesh:
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    s.apply_translation(center)
    return s


def quad(corner: tuple[float, float, float], u: tuple[float, float, float], v: tuple[float, float, float]):
    """A single two-triangle quad (one-sided geometry, as scans and CAD exports often are)."""
    c, du, dv = (np.asarray(x, dtype=np.float64) for x in (corner, u, v))
    verts = np.array([c, c + du, c + du + dv, c + dv])
    return trimesh.Trimesh(verts, np.array([[0, 1, 2], [0, 2, 3]]), process=False)


def combine(parts: list[trimesh.Trimesh], name: str, normals: str = "smooth") -> Geometry:
    m = trimesh.util.concatenate(parts)
    return geometry_from_arrays(np.asarray(m.vertices), np.asarray(m.faces), normals=normals, mesh_id=f"sample:{name}")


def _still_life() -> SampleScene:
    parts = [
        box((4, 0.1, 4), (0, -0.05, 0)),
        box((4, 2.5, 0.1), (0, 1.25, -2.05)),
        box((0.7, 0.7, 0.7), (0.55, 0.35, -0.2)),
        sphere(0.45, (-0.6, 0.45, -0.8)),
        box((0.08, 1.4, 0.08), (-0.2, 0.7, 0.6)),
        trimesh.creation.torus(0.35, 0.12, major_sections=48, minor_sections=24).apply_translation((-0.9, 0.12, 0.4)),
    ]
    return SampleScene("still-life", combine(parts, "still-life"), (2.6, 2.2, 3.2), (0, 0.5, -0.5), 45.0, 0.5)


def _cornell_box() -> SampleScene:
    s, t = 2.0, 0.05
    # Walls 5 cm thick that overlap at the room's edges, as a room's walls are joined. Slabs that met only
    # along the inner edge lines left a notch outside all 12 edges, and rays aimed near an edge crossed only a
    # sliver of solid there, which ssrt's steps (R / 8) could not see: its three-wall corners read +0.07 too
    # open (6x6 pixels, 512²) against +0.025 with the walls joined; the inside, and so the truth, is the same.
    parts = [
        box((s + 2 * t, t, s + t), (0, -t / 2, -t / 2)),
        box((s + 2 * t, t, s + t), (0, s + t / 2, -t / 2)),
        box((t, s, s + t), (-s / 2 - t / 2, s / 2, -t / 2)),
        box((t, s, s + t), (s / 2 + t / 2, s / 2, -t / 2)),
        box((s, s, t), (0, s / 2, -s / 2 - t / 2)),
    ]
    tall = box((0.6, 1.2, 0.6), (0, 0, 0))
    tall.apply_transform(trimesh.transformations.rotation_matrix(np.radians(18), (0, 1, 0)))
    tall.apply_translation((-0.35, 0.6, -0.3))
    short = box((0.6, 0.6, 0.6), (0, 0, 0))
    short.apply_transform(trimesh.transformations.rotation_matrix(np.radians(-17), (0, 1, 0)))
    short.apply_translation((0.4, 0.3, 0.3))
    parts += [tall, short]
    return SampleScene("cornell-box", combine(parts, "cornell-box"), (0, 1.0, 3.6), (0, 1.0, 0), 40.0, 0.4)


def _stairs() -> SampleScene:
    parts = [box((4, 0.1, 4), (0, -0.05, 0))]
    for i in range(6):
        parts.append(box((1.6, 0.2 * (i + 1), 0.35), (0, 0.1 * (i + 1), -0.35 * i)))
    parts.append(box((0.1, 2.0, 3.0), (0.85, 1.0, -0.9)))
    return SampleScene("stairs", combine(parts, "stairs"), (-2.4, 2.0, 2.2), (0, 0.5, -0.8), 45.0, 0.3)


def _crease() -> SampleScene:
    parts = [box((4, 0.1, 4), (0, -0.05, 0)), box((4, 3, 0.1), (0, 1.5, -2.05))]
    return SampleScene("crease", combine(parts, "crease"), (0, 1.2, 1.8), (0, 0.3, -2.0), 50.0, 0.5)


_BUILDERS = {
    SampleName.still_life: _still_life,
    SampleName.cornell_box: _cornell_box,
    SampleName.stairs: _stairs,
    SampleName.crease: _crease,
}


@cache
def get_sample(name: SampleName | str) -> SampleScene:
    return _BUILDERS[SampleName(name)]()
