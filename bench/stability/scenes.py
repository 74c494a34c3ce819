"""The stability suite's hard cases: procedural scenes that each provoke one way screen-space AO (or the
service around it) goes wrong, with the cameras that show it. Shared by ``python -m bench.stability``
(docs/stability.md) and tests/gl/test_stability.py, which renders the same scenes smaller.

Every builder returns a :class:`Case`: geometry, an AO radius suited to it, named shots (cameras) and the
face ranges of its named parts, so a measurement can be restricted to the pixels of one part (the wall
behind a fence, the pixels around a floating box, one cluster of the depth-precision row).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache

import numpy as np
import trimesh

from bench.scenes import mesh_path
from service.scene.mesh import Geometry, geometry_from_arrays, load_mesh
from service.scene.samples import box, get_sample, quad, sphere
from service.scene.views import CameraSpec


@dataclass(frozen=True)
class Shot:
    """A named view of a case: its camera and, where the case needs them, its own size and near/far."""

    name: str
    camera: CameraSpec
    width: int | None = None  # None: the run's square size
    height: int | None = None
    near: float | None = None
    far: float | None = None


def shot(
    name: str,
    eye: Sequence[float],
    target: Sequence[float],
    fov_y_deg: float = 45.0,
    *,
    width: int | None = None,
    height: int | None = None,
    near: float | None = None,
) -> Shot:
    """A look-at shot."""
    return Shot(name, CameraSpec.look_at(eye, target, fov_y_deg=fov_y_deg), width, height, near)


@dataclass(frozen=True)
class Case:
    name: str
    title: str
    provokes: str  # what goes wrong, in a sentence
    geometry: Geometry
    radius: float
    shots: tuple[Shot, ...]
    parts: dict[str, tuple[int, int]] = field(default_factory=dict)  # name -> [first, last) face index

    def shot(self, name: str) -> Shot:
        return next(s for s in self.shots if s.name == name)


def _assemble(
    named: list[tuple[str, trimesh.Trimesh]], mesh_id: str, normals: str = "smooth", crease_angle_deg: float = 30.0
) -> tuple[Geometry, dict[str, tuple[int, int]]]:
    """Concatenate named parts into one Geometry and record each part's face range. Parts are kept apart
    for the normals (no welding across parts) exactly as samples.combine does."""
    vs, fs, parts, nv, nf = [], [], {}, 0, 0
    order = list(dict.fromkeys(name for name, _ in named))
    named = sorted(named, key=lambda item: order.index(item[0]))  # a part's pieces in one face range
    for name, m in named:
        v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
        vs.append(v)
        fs.append(f + nv)
        first = parts.get(name, (nf, nf))[0]
        parts[name] = (min(first, nf), nf + len(f))
        nv += len(v)
        nf += len(f)
    g = geometry_from_arrays(
        np.concatenate(vs), np.concatenate(fs), normals=normals, crease_angle_deg=crease_angle_deg, mesh_id=mesh_id
    )
    if len(g.faces) != nf:  # intake drops only zero-area faces, which these builders never make
        raise AssertionError(f"{mesh_id}: intake changed the face count ({nf} -> {len(g.faces)})")
    return g, parts


def _floor(size: float = 8.0) -> trimesh.Trimesh:
    return box((size, 0.1, size), (0, -0.05, 0))


# -- 1. creases and corners ---------------------------------------------------------------------------


@cache
def creases() -> Case:
    g, parts = _assemble(
        [
            ("floor", _floor()),
            ("back wall", box((8, 3, 0.1), (0, 1.5, -2.05))),
            ("left wall", box((0.1, 3, 8), (-2.05, 1.5, 0))),
            ("step", box((1.0, 0.5, 0.6), (0.4, 0.25, -1.7))),
        ],
        "stability-creases",
    )
    shots = (
        shot("corner", (0.9, 1.3, 0.9), (-2.0, 0.3, -2.0), 55.0),
        # Back to the left wall, looking down at the floor beside it: the wall that occludes the floor
        # strip at the bottom of the image is behind the camera.
        shot("wall-behind", (-1.95, 1.0, -0.3), (-0.6, 0.0, -0.3), 80.0),
    )
    return Case(
        "creases",
        "Creases and corners",
        "under-occlusion where the occluder is off screen or behind the camera (screen space cannot see it)",
        g,
        0.5,
        shots,
        parts,
    )


# Where each corner of the joints case stands along x (its inner corner at x - 1): the joined copy far enough
# along -x to be out of the other's views.
JOINT_CORNERS = {"notched": 0.0, "joined": -20.0}


@cache
def joints() -> Case:
    """A room's corner of three 5 cm slabs, twice (JOINT_CORNERS): meeting only along their inner edges (each
    pair leaves an empty notch outside the edge, as the cornell-box sample's walls did) and run on to overlap
    as joined walls do. The inside, and so the truth, is the same; screen-space rays aimed near an
    edge of the first cross only a sliver of solid."""
    t = 0.05
    named = []
    for name, x0 in JOINT_CORNERS.items():
        e = t if name == "joined" else 0.0
        named += [
            (f"{name} floor", box((2 + e, t, 2 + e), (x0 - e / 2, -t / 2, -e / 2))),
            (f"{name} back wall", box((2, 2, t), (x0, 1, -1 - t / 2))),
            (f"{name} left wall", box((t, 2, 2 + e), (x0 - 1 - t / 2, 1, -e / 2))),
        ]
    g, parts = _assemble(named, "stability-joints")
    shots = tuple(
        # the cornell-box sample's view of its lower left corner, the eye a little off the symmetry plane
        shot(name, (x0 + 0.013, 1.007, 3.6), (x0, 1.0, 0.0), 40.0, width=512, height=512)
        for name, x0 in JOINT_CORNERS.items()
    )
    return Case(
        "joints",
        "Walls meeting edge to edge (a three-slab corner, notched and joined)",
        "light leaking along a room's edges where thin walls meet without overlapping: a ray crosses a sliver",
        g,
        0.4,
        shots,
        parts,
    )


# -- 2. thin occluders --------------------------------------------------------------------------------


@cache
def thin() -> Case:
    named = [("floor", _floor()), ("wall", box((8, 3, 0.1), (0, 1.5, -1.05)))]
    for i in range(-5, 6):
        named.append(("poles", box((0.03, 1.4, 0.03), (0.2 * i, 0.7, -0.7))))
    for y in (0.5, 1.1):
        named.append(("slats", box((2.3, 0.03, 0.03), (0.0, y, -0.65))))
    g, parts = _assemble(named, "stability-thin")
    return Case(
        "thin",
        "Thin occluders (a fence before a wall)",
        "over-occlusion and halos: a depth buffer cannot tell a thin pole from a solid column behind it",
        g,
        0.4,
        (shot("fence", (0.4, 1.1, 1.9), (0.0, 0.6, -0.9), 50.0),),
        parts,
    )


# -- 3. depth discontinuities -------------------------------------------------------------------------


@cache
def discontinuity() -> Case:
    g, parts = _assemble(
        [
            ("floor", _floor()),
            ("wall", box((8, 4, 0.1), (0, 2, -3.05))),
            ("box", box((0.8, 0.8, 0.8), (0.2, 1.1, -1.3))),
        ],
        "stability-discontinuity",
    )
    return Case(
        "discontinuity",
        "Depth discontinuities (a box floating before a far wall)",
        "halos and dark outlines on the far surface around a near object's silhouette",
        g,
        0.5,
        (shot("floating-box", (1.0, 1.6, 2.4), (0.0, 1.0, -2.0), 45.0),),
        parts,
    )


# -- 4. grazing angles --------------------------------------------------------------------------------


@cache
def grazing() -> Case:
    plane = quad((-200, 0, 200), (400, 0, 0), (0, 0, -400))
    g, parts = _assemble([("plane", plane), ("box", box((0.6, 0.6, 0.6), (0.0, 0.3, -4.0)))], "stability-grazing")
    shots = tuple(
        shot(f"{deg:g}deg", (0.0, 6.0 * float(np.tan(np.radians(deg))), 0.0), (0.0, 0.0, -6.0), 45.0)
        for deg in (5.0, 10.0)
    )
    return Case(
        "grazing",
        "Grazing angles (a large plane at 5 and 10 degrees to the view)",
        "self-occlusion acne and banding: at grazing angles one pixel spans much depth, quantised to 16 bits",
        g,
        0.5,
        shots,
        parts,
    )


# -- 5. screen edges ----------------------------------------------------------------------------------


@cache
def screen_edge() -> Case:
    g, parts = _assemble(
        [
            ("floor", _floor()),
            ("wall", box((8, 3, 0.1), (0, 1.5, -2.05))),
            ("pillar", box((0.3, 2.0, 0.3), (-0.95, 1.0, -1.0))),
        ],
        "stability-screen-edge",
    )
    # Looking down at the floor before the wall: the wall's foot is in the top rows and the wall above the
    # frame; the pillar stands just off the left edge.
    return Case(
        "screen-edge",
        "Screen edges (occluders just outside the frame)",
        "missing occlusion near the image border from geometry the frame does not show",
        g,
        0.5,
        (shot("floor", (-0.1, 1.0, -0.55), (-0.1, 0.0, -1.2), 50.0),),
        parts,
    )


# -- 6. depth precision -------------------------------------------------------------------------------

DEPTH_DISTANCES = (0.1, 1.0, 10.0, 100.0, 1000.0)
DEPTH_RADIUS_FRACTION = 0.03  # each cluster's natural AO radius, as a fraction of its distance


@cache
def depth_precision() -> Case:
    """Five identical clusters (a tile, a back plate, a box and a ball: creases and contacts), at 0.1 to
    1000 units from the camera and scaled with their distance so that each fills a fifth of the image.
    One render uses one radius, so each cluster is measured in the render whose radius suits it."""
    named = []
    columns = np.linspace(-0.8, 0.8, len(DEPTH_DISTANCES))
    for d, col in zip(DEPTH_DISTANCES, columns, strict=True):
        s = 0.28 * d
        cx, cy, cz = col * d, -0.12 * d, -d
        name = f"{d:g}"
        named += [
            (name, box((s, 0.05 * s, s), (cx, cy - 0.025 * s, cz))),
            (name, box((s, 0.8 * s, 0.05 * s), (cx, cy + 0.4 * s, cz - 0.5 * s))),
            (name, box((0.35 * s, 0.35 * s, 0.35 * s), (cx - 0.2 * s, cy + 0.175 * s, cz - 0.25 * s))),
            (name, sphere(0.15 * s, (cx + 0.25 * s, cy + 0.15 * s, cz + 0.1 * s), subdivisions=3)),
        ]
    g, parts = _assemble(named, "stability-depth")
    return Case(
        "depth",
        "Depth precision (objects from 0.1 to 1000 units)",
        "the 16-bit linear depth spends its steps evenly over [0, far]: near objects get steps of far/65535, "
        "which can exceed their AO radius",
        g,
        DEPTH_RADIUS_FRACTION,  # times the cluster's distance: see depth_radius
        (shot("row", (0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 32.0, width=400, height=100),),
        parts,
    )


def depth_radius(distance: float) -> float:
    return DEPTH_RADIUS_FRACTION * distance


# -- 7. scale -----------------------------------------------------------------------------------------

SCALES = (1e-3, 1e4, 2.0**-10, 2.0**13)


def scaled_still_life(scale: float) -> Case:
    """The still-life sample with every coordinate, the camera and the radius multiplied by ``scale``."""
    s = get_sample("still-life")
    v = s.geometry.vertices.astype(np.float64) * scale
    g = geometry_from_arrays(v, s.geometry.faces, normals="smooth", mesh_id=f"stability-scale-{scale!r}")
    view = shot(
        "still-life",
        tuple(float(x) * scale for x in s.eye),
        tuple(float(x) * scale for x in s.target),
        s.fov_y_deg,
    )
    return Case("scale", "Scale", "", g, s.radius * scale, (view,))


# -- 8. normals: wide fields of view, low-poly faceting -----------------------------------------------


@cache
def wide_normals() -> Case:
    """Balls and round pillars along the whole width, near the screen edges at fov 90 and 120: their sides
    turn away from the optical axis while still facing the eye (camera-space n.z < 0)."""
    named = [("floor", _floor(12.0))]
    for x in (-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0):
        named.append(("balls", sphere(0.35, (x, 0.35, -0.6), subdivisions=4)))
        pillar = trimesh.creation.cylinder(radius=0.18, height=2.0, sections=48)
        pillar.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
        pillar.apply_translation((x + 0.5, 1.0, -1.8))
        named.append(("pillars", pillar))
    g, parts = _assemble(named, "stability-wide-normals")
    shots = tuple(shot(f"fov{fov}", (0.0, 1.1, 0.9), (0.0, 0.5, -1.5), float(fov)) for fov in (90, 120))
    return Case(
        "normals",
        "Normals at wide fields of view",
        "visible normals with camera-space z < 0 (perspective), which the camera-space packing mirrors",
        g,
        0.4,
        shots,
        parts,
    )


def _on_ground(mesh: trimesh.Trimesh, size: float) -> list[tuple[str, trimesh.Trimesh]]:
    lo = mesh.bounds[0]
    hi = mesh.bounds[1]
    centre = (lo + hi) / 2
    mesh = mesh.copy()
    mesh.apply_translation((-centre[0], -lo[1], -centre[2]))
    return [("object", mesh), ("ground", box((3 * size, 0.02 * size, 3 * size), (0, -0.01 * size, 0)))]


FACET_CREASE = 80.0  # "smooth" shading of the low-poly models: split only at edges sharper than this


@cache
def faceting(model: str, normals: str) -> Case:
    """Low-poly models, flat or smooth shaded (crease angle FACET_CREASE, so that nearly every edge of the
    model is smoothed): suzanne (500 faces) or an icosphere of 80 faces."""
    if model == "suzanne":
        g0 = load_mesh(mesh_path("suzanne.obj").read_bytes(), "suzanne.obj", normals="flat")
        # one copy per face corner (flat): rebuild a welded trimesh for placement
        m = trimesh.Trimesh(g0.vertices.astype(np.float64), g0.faces.astype(np.int64), process=True)
    else:
        m = trimesh.creation.icosphere(subdivisions=1, radius=0.5)
    size = float(np.linalg.norm(m.bounds[1] - m.bounds[0]))
    g, parts = _assemble(
        _on_ground(m, size), f"stability-faceting-{model}-{normals}", normals=normals, crease_angle_deg=FACET_CREASE
    )
    target = (0.0, 0.35 * float(m.extents[1]), 0.0)
    a, e, dist = np.radians(20.0), np.radians(20.0), 1.3 * size
    eye = (dist * np.cos(e) * np.sin(a), target[1] + dist * np.sin(e), dist * np.cos(e) * np.cos(a))
    return Case(
        "faceting",
        f"Low-poly faceting: {model}, {normals} normals",
        "smooth normals on a faceted surface tilt the AO hemisphere into the facets (self-occlusion)",
        g,
        0.12 * size,
        (shot(model, tuple(float(x) for x in eye), target, 40.0),),
        parts,
    )


# -- 9. bad geometry that is still a mesh -------------------------------------------------------------

BAD_GEOMETRY = ("degenerate", "duplicated", "inverted", "mixed-winding", "open", "non-manifold", "zero-normals")


def _base_arrays() -> tuple[np.ndarray, np.ndarray]:
    parts = [
        box((4, 0.1, 4), (0, -0.05, 0)),
        box((0.7, 0.7, 0.7), (0.45, 0.35, -0.2)),
        sphere(0.4, (-0.5, 0.4, -0.3), subdivisions=3),
    ]
    m = trimesh.util.concatenate(parts)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def bad_arrays(kind: str) -> tuple[np.ndarray, np.ndarray, str, np.ndarray | None]:
    """(vertices, faces, normals mode, file normals or None) of the small scene (floor, box, ball) spoiled
    one way, before intake: each a mesh a client may well send."""
    v, f = _base_arrays()
    rng = np.random.default_rng(BAD_GEOMETRY.index(kind))
    if kind == "degenerate":
        # zero-area faces (a repeated index, collinear corners: intake drops those) and slivers it keeps
        # (a millionth of an edge wide), on the surfaces
        k = 400
        picks = rng.integers(0, len(f), k)
        corners = v[f[picks]]
        a, b = corners[:, 0], corners[:, 1]
        extra_v = np.concatenate([a, b, (a + b) / 2, (a + b) / 2 + 1e-6 * (corners[:, 2] - a)])
        n0, idx = len(v), np.arange(k)
        repeated = np.stack([f[picks, 0], f[picks, 0], f[picks, 1]], axis=1)
        collinear = np.stack([n0 + idx, n0 + k + idx, n0 + 2 * k + idx], axis=1)
        sliver = np.stack([n0 + idx, n0 + k + idx, n0 + 3 * k + idx], axis=1)
        return np.concatenate([v, extra_v]), np.concatenate([f, repeated, collinear, sliver]), "smooth", None
    if kind == "duplicated":
        # nothing welded (a vertex per face corner) and every face twice, once with its corners rotated
        v = v[f].reshape(-1, 3)
        f = np.arange(len(v)).reshape(-1, 3)
        return v, np.concatenate([f, f[:, [1, 2, 0]]]), "smooth", None
    if kind == "inverted":
        return v, f[:, ::-1].copy(), "smooth", None
    if kind == "mixed-winding":
        flip = rng.random(len(f)) < 0.5
        return v, np.where(flip[:, None], f[:, ::-1], f), "smooth", None
    if kind == "open":
        # the box without its top and front, the ball without its upper half: open shells seen into
        centroids = v[f].mean(axis=1)
        in_box = np.all(np.abs(centroids - [0.45, 0.35, -0.2]) <= 0.351, axis=1)
        box_open = in_box & ((centroids[:, 1] > 0.69) | (centroids[:, 2] > 0.14))
        ball = np.linalg.norm(centroids - [-0.5, 0.4, -0.3], axis=1) < 0.41
        return v, f[~(box_open | (ball & (centroids[:, 1] > 0.45)))], "smooth", None
    if kind == "non-manifold":
        # a "book" of four quads sharing one edge, standing on the floor, and a fin through the box
        quads = []
        spine = np.array([[-0.2, 0.0, 0.5], [-0.2, 0.6, 0.5]])
        for ang in np.radians([0, 50, 110, 160]):
            tip = 0.5 * np.array([np.cos(ang), 0.0, np.sin(ang)])
            quads.append(np.array([spine[0], spine[1], spine[1] + tip, spine[0] + tip]))
        quads.append(np.array([[0.1, 0.1, -0.2], [0.8, 0.1, -0.2], [0.8, 0.6, -0.2], [0.1, 0.6, -0.2]]))
        extra_f = [len(v) + 4 * i + np.array([[0, 1, 2], [0, 2, 3]]) for i in range(len(quads))]
        return np.concatenate([v, *quads]), np.concatenate([f, *extra_f]), "smooth", None
    if kind == "zero-normals":
        # the file's own normals, all zero (a broken exporter): intake and the shaders must cope
        return v, f, "auto", np.zeros_like(v)
    raise ValueError(f"unknown bad-geometry kind {kind!r}")


def bad_obj(kind: str) -> bytes:
    """The spoiled scene as an OBJ file (with its zero normals as vn lines where it has them)."""
    v, f, _, vn = bad_arrays(kind)
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in v]
    if vn is not None:
        lines += [f"vn {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in vn]
        lines += [f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}" for a, b, c in f]
    else:
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    return ("\n".join(lines) + "\n").encode()


@cache
def bad_geometry(kind: str) -> Case:
    v, f, normals, vn = bad_arrays(kind)
    g = geometry_from_arrays(v, f, normals=normals, vertex_normals=vn, mesh_id=f"stability-bad-{kind}")
    return Case(
        "bad-geometry",
        f"Bad geometry: {kind}",
        "meshes that are still meshes: no NaN, AO close to the truth",
        g,
        0.4,
        (shot(kind, (1.6, 1.3, 1.9), (0.0, 0.3, -0.2), 45.0),),
    )


# -- 10. cameras --------------------------------------------------------------------------------------

EMPTY_SHOTS = ("behind", "outside-frustum")


@cache
def cameras() -> Case:
    s = get_sample("still-life")
    eye, target = np.array(s.eye), np.array(s.target)
    far_eye = target + (eye - target) / np.linalg.norm(eye - target) * 230.0  # fov 1: the scene still fits
    shots = (
        shot("inside", (0.7, 0.5, 0.05), (0.35, 0.15, -0.55), 100.0),  # inside the closed box
        shot("behind", (0.0, 1.0, 5.0), (0.0, 1.0, 10.0), 45.0),  # the mesh wholly behind the camera
        shot("outside-frustum", (0.0, 1.0, 5.0), (20.0, 1.0, 5.0), 45.0),
        shot("near-cut", s.eye, s.target, s.fov_y_deg, near=3.6),  # the near plane cuts the box and ball
        shot("fov1", tuple(float(x) for x in far_eye), s.target, 1.0),
        shot("fov170", (0.1, 0.8, 0.6), (0.55, 0.2, -0.2), 170.0),
        shot("wide-2048x8", s.eye, s.target, 1.0, width=2048, height=8),
        shot("tall-8x2048", s.eye, s.target, 90.0, width=8, height=2048),
    )
    return Case(
        "cameras",
        "Cameras",
        "inside the mesh, the mesh behind or beside the frustum (an empty image, not an error), the near "
        "plane cutting it, fov 1 and 170 degrees, 2048x8 and 8x2048 images",
        s.geometry,
        s.radius,
        shots,
    )


# -- 11. temporal stability ---------------------------------------------------------------------------

ORBIT_STEP_DEG = 0.5


def orbit(frames: int) -> Case:
    """The still-life sample seen from its own camera turned about the vertical through its target in
    0.5-degree steps."""
    s = get_sample("still-life")
    eye, target = np.array(s.eye), np.array(s.target)
    shots = []
    for i in range(frames):
        a = np.radians(ORBIT_STEP_DEG * i)
        rel = eye - target
        rot = np.array([rel[0] * np.cos(a) + rel[2] * np.sin(a), rel[1], -rel[0] * np.sin(a) + rel[2] * np.cos(a)])
        shots.append(shot(f"frame{i:02d}", tuple(float(x) for x in target + rot), s.target, s.fov_y_deg))
    return Case(
        "temporal",
        "Temporal stability (an orbit in 0.5-degree steps)",
        "flicker: the screen-fixed noise and the blur see a slightly different surface every frame",
        s.geometry,
        s.radius,
        tuple(shots),
    )
