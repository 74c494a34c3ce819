"""AO bakes: per-vertex AO and AO textures in UV space, with the AO definition every render uses
(cosine-weighted obscurance within radius R, 1 = open; service/raytrace.py).

Texture: the mesh is rasterised at its UVs in the GL context (``UvRasterizer``, conservative: every texel a
triangle's UV footprint touches is drawn, the triangle holding the texel's centre winning). Each drawn texel
takes the point of its triangle nearest to the texel's centre (the centre itself inside the triangle, a point
on its edge outside), so texels on both sides of a UV seam lie on the very same 3D edge and see the same
surface; the shading normal there is the barycentric mix of the corner normals. Embree then traces the AO
rays from those points (``Tracer.ambient_occlusion``), the charts are dilated by ``margin_px`` texels
(nearest chart texel, Euclidean) so filtering and mip-maps never reach the background.

Per vertex: one AO point per (welded position, corner normal), so vertices duplicated at UV seams get one
value, and a vertex on a crease averages the AO of its normals weighted by corner angle (a cube's corner is
open, as each of its faces says). Vertices no face uses get 1.

Denoising (off by default: stratified rays already meet the accuracy targets at 64 rays, docs/bakes.md): a
cross-bilateral filter over surface neighbours (one ring for vertices, 5x5 texels for textures, weights on 3D
distance against R and on normal agreement) trades the noise of few rays for a little bias.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from service.render import bake_kernels
from service.render.bake_texture import denoise_texels, dilate, texel_points
from service.render.raytrace import BACKSTEP, EPS_REL, Tracer
from service.scene import normals as normals_module
from service.scene.bake_source import BakeSource
from service.scene.camera import Y_UP, up_frame
from service.scene.views import Vec3

# Points per Tracer call: ~2 M rays at 64 a point, a few tenths of a second, so progress moves and a
# cancellation is seen within that.
CHUNK_POINTS = 32768
# The floor's distance below the lowest vertex, in self-hit offsets: more than the BACKSTEP + 1 offsets an AO
# origin can move down (see ground_quad).
FLOOR_GAP = 2.0 * BACKSTEP


class BakeCancelled(Exception):
    pass


ProgressFn = Callable[[str, float], None]  # (stage, overall fraction 0..1)


@dataclass
class BakeOptions:
    outputs: tuple[str, ...] = ("vertex", "texture")
    texture_size: int = 1024
    samples: int = 64
    radius: float = 0.1
    margin_px: int = 16
    ground: bool = False
    up: Vec3 = Y_UP  # the ground's normal
    denoise: bool = False
    seed: int = 0


@dataclass
class BakeArrays:
    vertex_ao: np.ndarray | None = None  # (V,) float32, file order
    texture: np.ndarray | None = None  # (S, S) float32, row 0 = top (v = 1), background 1
    coverage: np.ndarray | None = None  # (S, S) bool, texels a chart touches
    corner_uv: np.ndarray | None = None  # (F, 3, 2) the UVs the texture was baked in
    timings_ms: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------------------------------
# the scene that occludes: the mesh and, on request, the ground
# --------------------------------------------------------------------------------------------------


def ground_quad(source: BakeSource, radius: float, up: Vec3 = Y_UP) -> tuple[np.ndarray, np.ndarray]:
    """Two triangles standing in for an infinite floor facing ``up`` under the mesh's lowest point. No AO ray
    (length R) from the mesh reaches past the mesh's extent along the floor grown by R, so that square is
    infinite enough. It sits FLOOR_GAP self-hit offsets below the lowest vertex: a point resting on it, its
    normal down, still starts its rays above the floor (moved BACKSTEP offsets along its free-space direction,
    then one along its normal: 5 in all) and is closed, as a contact is.
    """
    # The floor's axes (camera.up_frame: Y up gives x, y, z exactly, so those corners are the world's own).
    right, u, front = up_frame(up)
    v = source.vertices.astype(np.float64)
    a, h, b = v @ right, v @ u, v @ front
    grow = 2.0 * radius + 1e-3 * source.diagonal
    a0, a1, b0, b1 = a.min() - grow, a.max() + grow, b.min() - grow, b.max() + grow
    lowest = float(h.min())

    def at(height: float) -> np.ndarray:
        ab = np.array([[a0, b0], [a1, b0], [a1, b1], [a0, b1]])
        return ab[:, :1] * right + height * u + ab[:, 1:] * front

    # The offset Tracer will use for the mesh and floor together (the same formula as Tracer's scale).
    allv = np.concatenate([source.vertices, at(lowest)])
    diag = float(np.linalg.norm(allv.max(axis=0) - allv.min(axis=0)))
    eps = EPS_REL * max(diag, float(np.abs(allv).max()))
    corners = at(lowest - FLOOR_GAP * eps)
    base = len(source.vertices)
    faces = np.array([[0, 2, 1], [0, 3, 2]], dtype=np.int64) + base  # wound to face up
    return corners, faces


def build_tracer(source: BakeSource, radius: float, ground: bool, up: Vec3 = Y_UP) -> Tracer:
    v, f = source.vertices, source.faces
    if ground:
        gv, gf = ground_quad(source, radius, up)
        v, f = np.concatenate([v, gv]), np.concatenate([f, gf])
    return Tracer(v, f)


def _trace(
    tracer: Tracer,
    points: np.ndarray,
    normals: np.ndarray,
    ids: np.ndarray,
    opts: BakeOptions,
    on_chunk: Callable[[int], None],
    order: np.ndarray | None = None,
) -> np.ndarray:
    """AO at points in chunks (results do not depend on the chunking: each point's pattern is keyed on its id),
    traced in ``order`` when given (a permutation of the points; the values do not depend on it either)."""
    out = np.empty(len(points), dtype=np.float32)
    for s in range(0, len(points), CHUNK_POINTS):
        e = min(len(points), s + CHUNK_POINTS)
        sel = slice(s, e) if order is None else order[s:e]
        out[sel] = tracer.ambient_occlusion(
            points[sel], normals[sel], opts.radius, opts.samples, opts.seed, point_ids=ids[sel]
        )
        on_chunk(e - s)
    return out


class PreparedScenes:
    """What a per-vertex bake prepares before its first ray, kept for the next bakes of the same mesh (the
    bake worker holds one): the Embree scene (with or without the ground, whose size follows R) and the AO
    points. The last ``size`` meshes, and no more than ``max_triangles`` triangles of scenes beyond the newest
    one (Embree's BVH is ~100 bytes a triangle)."""

    def __init__(self, size: int = 4, max_triangles: int = 4_000_000) -> None:
        self.size, self.max_triangles = max(int(size), 1), int(max_triangles)
        self._tracers: OrderedDict[tuple[str, bool, float | None, Vec3 | None], Tracer] = OrderedDict()
        self._points: OrderedDict[str, VertexPoints] = OrderedDict()

    def tracer(self, source: BakeSource, radius: float, ground: bool, up: Vec3 = Y_UP) -> tuple[Tracer, bool]:
        k = (source.key, bool(ground), float(radius) if ground else None, tuple(up) if ground else None)
        hit = self._tracers.get(k)
        if hit is not None:
            self._tracers.move_to_end(k)
            return hit, True
        tracer = self._tracers[k] = build_tracer(source, radius, ground, up)
        while len(self._tracers) > 1 and (
            len(self._tracers) > self.size or sum(len(t.faces) for t in self._tracers.values()) > self.max_triangles
        ):
            self._tracers.popitem(last=False)
        return tracer, False

    def vertex_points(self, source: BakeSource) -> tuple[VertexPoints, bool]:
        hit = self._points.get(source.key)
        if hit is not None:
            self._points.move_to_end(source.key)
            return hit, True
        pts = self._points[source.key] = vertex_points(source)
        while len(self._points) > self.size:
            self._points.popitem(last=False)
        return pts, False


# --------------------------------------------------------------------------------------------------
# per vertex
# --------------------------------------------------------------------------------------------------


def corner_angles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) interior angle at each face corner (compiled: bake_kernels.corner_angles)."""
    return bake_kernels.corner_angles(vertices, faces)


@dataclass
class VertexPoints:
    """The AO points of a per-vertex bake and how corners map to them."""

    positions: np.ndarray  # (P, 3)
    normals: np.ndarray  # (P, 3) unit
    corner_point: np.ndarray  # (F*3,) point of each face corner
    weights: np.ndarray  # (F*3,) corner angle
    free: np.ndarray  # (P, 3) direction into free space (mean normal of the welded vertex), for the origin
    order: np.ndarray  # (P,) the order to trace them in (bake_kernels.morton_order); ids stay 0..P-1


def mean_corner_normals(
    source: BakeSource, welded: tuple[np.ndarray, int] | None = None, angles: np.ndarray | None = None
) -> np.ndarray:
    """(F, 3, 3) at each corner, the unit angle-weighted mean of every corner normal at its welded position.
    At a crease the corner normal belongs to one face; an origin moved along it stays in the plane of the
    other face (a concave edge: Embree then reports hits at t ~ 0 and the point reads black, as the cube's
    inward-wound corners did). The mean points into the free wedge between the faces, so a small step along
    it leaves every plane through the point (the bake's counterpart of reference_ao's step back along the
    primary ray). ``welded``: weld_ids of the vertices, ``angles``: corner_angles, when already known."""
    v, f = source.vertices, source.faces
    ids, count = weld_ids(v) if welded is None else welded
    if angles is None:
        angles = corner_angles(v, f)
    own = source.corner_normals.reshape(-1, 3)
    mean = bake_kernels.mean_normals(ids[f.reshape(-1)], count, angles.reshape(-1), own)
    return mean.reshape((*f.shape, 3))


def weld_ids(vertices: np.ndarray) -> tuple[np.ndarray, int]:
    """(V,) an id per distinct float32 position (the welding load_mesh does: normals.weld, its twin), ordered
    by position hash, so ids do not depend on the file's vertex order; and how many there are."""
    key, h = normals_module.weld_hash(vertices)
    first, inverse = bake_kernels.unique_first(h)
    if not bake_kernels.rows_agree(first, inverse, key.view(np.uint32)):  # a collision: sort the exact rows
        rows = key.view(np.dtype((np.void, key.dtype.itemsize * 3))).ravel()
        _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
    return inverse.reshape(-1), len(first)


_MIX = (np.uint64(0x9E3779B97F4A7C15), np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB))


def vertex_points(source: BakeSource) -> VertexPoints:
    v, f = source.vertices, source.faces
    welded = weld_ids(v)
    flat = f.reshape(-1)
    wid = welded[0][flat].astype(np.uint64)
    nrm = source.corner_normals.reshape(-1, 3)
    nbits = np.ascontiguousarray(nrm.astype(np.float32)).view(np.uint32).astype(np.uint64)
    # One 64-bit key per (welded position, normal): finding the distinct ones by hash is ~10x faster than
    # sorting 32-byte rows (the bunny: 0.3 -> 0.03 s with np.unique; bake_kernels.unique_first halves that
    # again); a collision is detected below and falls back to the exact rows.
    key = wid * _MIX[0] ^ (nbits[:, 0] | (nbits[:, 1] << np.uint64(32))) * _MIX[1] ^ nbits[:, 2] * _MIX[2]
    first, inverse = bake_kernels.unique_first(key)
    if not (bake_kernels.rows_agree(first, inverse, wid[:, None]) and bake_kernels.rows_agree(first, inverse, nbits)):
        rows = np.ascontiguousarray(np.column_stack([wid, nbits])).view(np.dtype((np.void, 32))).ravel()
        _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
    angles = corner_angles(v, f)
    positions = v[flat[first]]
    return VertexPoints(
        positions=positions,
        normals=nrm[first],
        corner_point=inverse,
        weights=angles.reshape(-1),
        free=mean_corner_normals(source, welded, angles).reshape(-1, 3)[first],
        order=bake_kernels.morton_order(positions),
    )


def vertex_values(source: BakeSource, pts: VertexPoints, ao_points: np.ndarray) -> np.ndarray:
    """Per file vertex: corner-angle-weighted mean of its corners' point AO; 1 where no face uses it."""
    flat = source.faces.reshape(-1)
    n = len(source.vertices)
    wsum = np.bincount(flat, weights=pts.weights, minlength=n)
    vsum = np.bincount(flat, weights=pts.weights * ao_points[pts.corner_point], minlength=n)
    out = np.ones(n, dtype=np.float64)
    ok = wsum > 0
    out[ok] = vsum[ok] / wsum[ok]
    return out.astype(np.float32)


def point_neighbours(source: BakeSource, pts: VertexPoints) -> tuple[np.ndarray, np.ndarray]:
    """Directed (i, j) pairs of AO points joined by a mesh edge, both ways."""
    c = pts.corner_point.reshape(-1, 3)
    a = np.concatenate([c[:, 0], c[:, 1], c[:, 2]])
    b = np.concatenate([c[:, 1], c[:, 2], c[:, 0]])
    pairs = np.unique(np.stack([np.concatenate([a, b]), np.concatenate([b, a])], axis=1), axis=0)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    return pairs[:, 0], pairs[:, 1]


def denoise_points(
    ao: np.ndarray, positions: np.ndarray, normals: np.ndarray, i: np.ndarray, j: np.ndarray, radius: float
) -> np.ndarray:
    """One cross-bilateral pass over point neighbours: w = exp(-d²/(2σ²))·max(0, n_i·n_j)^8, σ = R/4, the point
    itself weight 1. Neighbours across a crease (normals apart) or far along the surface count little."""
    d2 = ((positions[i] - positions[j]) ** 2).sum(axis=1)
    sigma = radius * 0.25
    cos = np.clip((normals[i] * normals[j]).sum(axis=1), 0.0, 1.0)
    w = np.exp(-d2 / (2 * sigma * sigma)) * cos**8
    n = len(ao)
    num = ao.astype(np.float64) + np.bincount(i, weights=w * ao[j], minlength=n)
    den = 1.0 + np.bincount(i, weights=w, minlength=n)
    return (num / den).astype(np.float32)


# --------------------------------------------------------------------------------------------------
# the whole bake
# --------------------------------------------------------------------------------------------------


def _prepare(
    source: BakeSource, opts: BakeOptions, want_vertex: bool, prepared: PreparedScenes | None
) -> tuple[Tracer, VertexPoints | None, bool]:
    """The Embree scene and, for a per-vertex bake, the AO points (both from ``prepared`` when it holds them),
    the scene built on a thread of its own meanwhile: Embree's build and these compiled loops release the GIL
    (the bunny: 81 -> 54 ms for both, 2 cores). Also whether both were cached."""

    def scene() -> tuple[Tracer, bool]:
        if prepared is None:
            return build_tracer(source, opts.radius, opts.ground, opts.up), False
        return prepared.tracer(source, opts.radius, opts.ground, opts.up)

    if not want_vertex:
        tracer, hit = scene()
        return tracer, None, hit
    with ThreadPoolExecutor(1, thread_name_prefix="bake-scene") as pool:
        pending = pool.submit(scene)
        pts, pts_hit = (vertex_points(source), False) if prepared is None else prepared.vertex_points(source)
        tracer, hit = pending.result()
    return tracer, pts, hit and pts_hit


class Progress:
    """Overall progress from the rays traced so far; preparation and encoding take small fixed slices."""

    PREPARE, ENCODE = 0.04, 0.04

    def __init__(self, report: ProgressFn, cancelled: Callable[[], bool], total_points: int, samples: int) -> None:
        self.report, self.cancelled = report, cancelled
        self.total = max(total_points, 1)
        self.samples = samples
        self.done = 0
        self.stage = "prepare"

    def check(self) -> None:
        if self.cancelled():
            raise BakeCancelled()

    def at(self, stage: str, fraction: float | None = None) -> None:
        self.stage = stage
        self.check()
        if fraction is None:
            fraction = self.PREPARE + (1 - self.PREPARE - self.ENCODE) * self.done / self.total
        self.report(stage, float(min(max(fraction, 0.0), 1.0)))

    def points(self, n: int) -> None:
        self.done += n
        self.at(self.stage)


def bake_arrays(
    source: BakeSource,
    opts: BakeOptions,
    corner_uv: np.ndarray | None,
    face_map_fn: Callable[[np.ndarray, int], np.ndarray] | None,
    report: ProgressFn | None = None,
    cancelled: Callable[[], bool] | None = None,
    prepared: PreparedScenes | None = None,
) -> BakeArrays:
    """Compute the asked outputs. ``corner_uv`` and ``face_map_fn`` (UvRasterizer.face_map, or coverage_numpy)
    are needed for a texture. ``prepared``: scenes and AO points kept from earlier bakes (none: built here)."""
    report = report or (lambda stage, f: None)
    cancelled = cancelled or (lambda: False)
    out = BakeArrays()
    timings = out.timings_ms
    t0 = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal t0
        t1 = time.perf_counter()
        timings[name] = round(timings.get(name, 0.0) + (t1 - t0) * 1000, 3)
        t0 = t1

    want_vertex = "vertex" in opts.outputs
    want_texture = "texture" in opts.outputs
    prog = Progress(report, cancelled, 0, opts.samples)
    prog.at("prepare", 0.0)
    tracer, pts, out.info["scene_cached"] = _prepare(source, opts, want_vertex, prepared)
    lap("scene")
    face_map = None
    index = pos = nrm = free = None
    if want_texture:
        assert corner_uv is not None and face_map_fn is not None
        face_map = face_map_fn(corner_uv, opts.texture_size)
        lap("raster")
        index, _, pos, nrm, free = texel_points(face_map, source, corner_uv, mean_corner_normals(source))
        lap("texels")
    n_points = (len(pts.positions) if pts is not None else 0) + (len(index) if index is not None else 0)
    prog.total = max(n_points, 1)
    prog.at("trace")
    if pts is not None:
        step = BACKSTEP * tracer.epsilon
        origins = pts.positions + step * pts.free
        ids = np.arange(len(pts.positions))
        ao_pts = _trace(tracer, origins, pts.normals, ids, opts, prog.points, pts.order)
        lap("trace_vertex")
        if opts.denoise:
            i, j = point_neighbours(source, pts)
            ao_pts = denoise_points(ao_pts, pts.positions, pts.normals, i, j, opts.radius)
            lap("denoise_vertex")
        out.vertex_ao = vertex_values(source, pts, ao_pts)
        out.info["vertex_points"] = len(pts.positions)
    if index is not None:
        assert face_map is not None and pos is not None and nrm is not None and free is not None
        size = opts.texture_size
        ao_tex = _trace(tracer, pos + BACKSTEP * tracer.epsilon * free, nrm, index, opts, prog.points)
        lap("trace_texture")
        covered = face_map > 0
        ao_img = np.ones(size * size, dtype=np.float32)
        ao_img[index] = ao_tex
        ao_img = ao_img.reshape(size, size)
        if opts.denoise:
            pos_img = np.zeros((size * size, 3))
            nrm_img = np.zeros((size * size, 3))
            pos_img[index], nrm_img[index] = pos, nrm
            prog.at("denoise")
            ao_img = denoise_texels(
                ao_img, covered, pos_img.reshape(size, size, 3), nrm_img.reshape(size, size, 3), opts.radius
            )
            lap("denoise_texture")
        prog.at("dilate")
        out.texture = dilate(ao_img, covered, opts.margin_px)
        out.coverage = covered
        out.corner_uv = corner_uv
        lap("dilate")
        out.info["texels"] = len(index)
        out.info["coverage"] = round(float(covered.mean()), 6)
    out.info["rays"] = n_points * opts.samples
    prog.at("encode", 1.0 - Progress.ENCODE)
    return out
