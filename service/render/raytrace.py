"""Ray-traced ambient occlusion on the CPU (Embree through ``embreex``, called directly): the ground truth
every screen-space method in the project is measured against.

The quantity (shared by every AO method here):

    AO(p) = 1/pi * ∫_hemisphere(n) V_R(p, w) max(0, n·w) dw,

V_R(p, w) = 1 when no geometry lies within distance R of p along w; 1 = open, 0 = fully occluded.

Estimator: cosine-weighted directions (Malley's method: a point on the unit disk lifted to the hemisphere has
density cos(theta)/pi), so AO is just the fraction of unoccluded rays. The disk points come from a
Hammersley set (stratified), randomised per point by a Cranley-Patterson shift and a rotation about the
normal, both drawn from a counter-based hash of (seed, point index): neighbouring pixels get decorrelated
patterns, and the result does not depend on chunking or thread count (bit-identical repeats). The
pattern lives in service/render/ray_pattern.py.

embreex facts this module relies on (measured with embreex 4.4.0.post1, checked again in the tests):
- ``run`` takes float32 arrays only (float64 raises); ``dists`` (tfar) is in units of the direction's
  length (parametric t), so directions are normalised here and t is a distance.
- ``query='OCCLUDED'`` returns int32: 0 for a hit, -1 for a miss. ``INTERSECT`` returns the primID
  (-1 = miss); ``output=True`` gives 'u', 'v' (barycentrics of vertices 1 and 2), 'Ng' (unnormalised,
  same orientation as (v1-v0)x(v2-v0)), 'tfar' (1e37 on a miss), 'primID', 'geomID'.
- ``run`` releases the GIL while tracing: a Python thread keeps running during a run() call, and on a 2-core
  Xeon ambient_occlusion went from 11.1 to 20.5 Mrays/s (64 rays a point; 14.0 -> 26.2 at 256) with two
  threads, so chunks go to a thread pool. Direction generation is ~15 ns a ray, tracing ~60 ns.

Where its library can be called directly (service/render/embree_native.py, the usual case), the scene is built
there (its TriangleMesh's Python-level copy was 105 of the 130 ms of the bunny's scene) and ambient_occlusion
makes, traces and counts the rays in one compiled loop, with the same answers bit for bit; closest hits still
go through embreex.
"""

from __future__ import annotations

import functools
import math
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from embreex import mesh_construction, rtcore_scene

from service.render import embree_hits, embree_native, ray_kernels, ray_pattern
from service.settings import available_cpus

# Rays per traced batch: bounds memory (about 100 bytes a ray of temporaries) while keeping embreex's
# per-call overhead negligible.
CHUNK_RAYS = 1 << 18
# Self-hit offset along the normal, relative to the scene's size (max of bbox diagonal and largest |coord|,
# since float32 error scales with the coordinates' magnitude). Measured (tilted planes, subdivided spheres,
# scene sizes 1e-3..1e3): self-hits on 2-10% of points at 1e-8, none from 1e-7 (about 2 float32 ulps).
# 2e-6 leaves a 20x margin while staying far below any useful AO radius.
EPS_REL = 2e-6
# reference_ao steps each AO origin back along its primary ray by BACKSTEP x the self-hit offset, so that a
# hit exactly on another surface's plane (a concave edge) leaves it: the distance to that plane is the step
# times the cosine between the ray and the plane's normal, so the step is a few offsets, for rays oblique
# to it (measured on the cornell-box sample, symmetric view: 157 black pixels at 0, none at 1 or 4).
BACKSTEP = 4.0

# Threads that trace (set by the worker process: its share of the cores beside llvmpipe); None = every core
# this process may use.
_THREADS: int | None = None


def set_threads(n: int | None) -> None:
    """How many threads trace; None: the usable cores (service.settings.available_cpus)."""
    global _THREADS
    _THREADS = None if n is None else max(1, int(n))


def _workers() -> int:
    return _THREADS or available_cpus()


def _unit(v: np.ndarray, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3), got {v.shape}")
    length = np.linalg.norm(v, axis=1, keepdims=True)
    if not (np.all(np.isfinite(length)) and np.all(length > 0)):
        raise ValueError(f"{name} must be finite and non-zero")
    return v / length


def _points(p: np.ndarray, name: str, finite: bool = True) -> np.ndarray:
    """(N, 3) float64 ``p``, checked; ``finite=False`` leaves that check to the caller (Tracer.prepare makes
    it in its chunks)."""
    p = np.asarray(p, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must be (N, 3), got {p.shape}")
    if finite and not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be finite")
    return p


_POOLS: dict[int, ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def _pool(workers: int) -> ThreadPoolExecutor:
    # One long-lived pool per size: a frame's trace should not pay for starting threads, and each pool
    # thread keeps its ray buffers (_RayBuffers) from one call to the next.
    with _POOLS_LOCK:
        pool = _POOLS.get(workers)
        if pool is None:
            pool = _POOLS[workers] = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="embree")
        return pool


def parallel_chunks(n: int, chunk: int, work: Callable[[int, int], None]) -> None:
    """Call work(start, stop) over [0, n) in chunks, on a thread pool when there is more than one chunk
    (embreex and the big NumPy ops release the GIL). Each chunk writes its own slice of the outputs."""
    if n == 0:
        return
    workers = _workers()
    # At least ~4 chunks a worker for load balance on small inputs, at most `chunk` items each for memory.
    chunk = max(1, min(chunk, -(-n // (4 * workers))))
    spans = [(s, min(n, s + chunk)) for s in range(0, n, chunk)]
    if len(spans) == 1 or workers == 1:
        for s, e in spans:
            work(s, e)
        return
    pool = _pool(workers)
    for f in [pool.submit(work, s, e) for s, e in spans]:
        f.result()  # re-raise worker exceptions


class _RayBuffers(threading.local):
    """Per-thread origins and directions of one chunk of occlusion rays, grown on demand and reused:
    allocating (and page-faulting) fresh ones per chunk cost about as much as generating the rays."""

    def __init__(self) -> None:
        self.size = 0

    def get(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        if m > self.size:
            self.size = m
            self.origins = np.empty((m, 3), dtype=np.float32)
            self.dirs = np.empty((m, 3), dtype=np.float32)
        return self.origins[:m], self.dirs[:m]


_BUFFERS = _RayBuffers()


@dataclass(frozen=True)
class AOPoints:
    """Surface points ready to trace (Tracer.prepare): (N, 3) float64 points, (3, N) float64 unit normal rows,
    and each point's (N,) float32 Cranley-Patterson shift and the cosine and sine of its frame's rotation."""

    points: np.ndarray
    normal_rows: np.ndarray
    shift: np.ndarray
    cos_a: np.ndarray
    sin_a: np.ndarray


class Tracer:
    """One triangle mesh in an Embree scene, built once; queries are thread-safe (Embree's committed scenes
    are read-only during traversal)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, robust: bool = True) -> None:
        """``robust``: Embree's watertight intersection (embree_native's module note: what the fast mode
        answers otherwise, and what it saves); the references keep it, the render worker's rtao does not."""
        v = np.asarray(vertices)
        f = np.asarray(faces)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise ValueError("vertices must be (V, 3) and faces (F, 3)")
        if not np.isfinite(v).all():
            raise ValueError("vertices must be finite")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError("face index out of range")
        self.vertices = np.ascontiguousarray(v, dtype=np.float32)
        self.faces = np.ascontiguousarray(f, dtype=np.int32)
        if len(v):
            diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
            self.scale = max(diag, float(np.abs(v).max()), np.finfo(np.float32).tiny)
        else:
            self.scale = 1.0
        self.epsilon = EPS_REL * self.scale
        self._scene: embree_native.NativeScene | rtcore_scene.EmbreeScene | None = None
        if len(self.faces):
            if embree_native.available():
                # Embree's own buffers and a compiled ray loop (embree_native: the bunny's scene 130 -> 25 ms)
                self._scene = embree_native.NativeScene(self.vertices, self.faces, robust)
            else:
                self._scene = rtcore_scene.EmbreeScene()
                mesh_construction.TriangleMesh(self._scene, self.vertices, self.faces)
                # embreex commits the scene lazily on the first run(); do it here, single-threaded, so that
                # concurrent first queries from the pool cannot race on the commit.
                one = np.zeros((1, 3), dtype=np.float32)
                self._scene.run(one, one + np.float32([0, 0, 1]), query="OCCLUDED")

    @property
    def native(self) -> embree_native.NativeScene | None:
        """The scene when Embree is called directly (its compiled loops take it), else None."""
        return self._scene if isinstance(self._scene, embree_native.NativeScene) else None

    # -- primary rays ---------------------------------------------------------------------------------

    def _first_hit_full(
        self, origins: np.ndarray, directions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """t, tri, normal (float64) as in first_hit, plus the hit position rebuilt from barycentrics:
        it lies on the triangle's plane up to vertex rounding, unlike o + t*d whose error grows with t."""
        o = _points(origins, "origins")
        d = _unit(directions, "directions") if len(o) else np.zeros((0, 3))
        if d.shape != o.shape:
            raise ValueError("origins and directions must have the same shape")
        n = len(o)
        t = np.full(n, np.inf, dtype=np.float32)
        tri = np.full(n, -1, dtype=np.int64)
        bary = np.zeros((n, 2), dtype=np.float64)
        if self._scene is not None:
            o32 = np.ascontiguousarray(o, dtype=np.float32)
            d32 = np.ascontiguousarray(d, dtype=np.float32)
            scene = self._scene

            def work(s: int, e: int) -> None:
                if isinstance(scene, embree_native.NativeScene):
                    # rtcIntersect1 on the scene the AO rays use: no second BVH (embreex's, ~100 bytes a
                    # triangle) for the primary rays
                    tfar, prim, u, v = embree_hits.closest(scene, o32[s:e], d32[s:e])
                else:
                    out = scene.run(o32[s:e], d32[s:e], output=True)
                    tfar, prim, u, v = out["tfar"], out["primID"], out["u"], out["v"]
                hit = prim >= 0
                tri[s:e] = np.where(hit, prim, -1)
                t[s:e] = np.where(hit, tfar, np.inf)
                bary[s:e, 0] = np.where(hit, u, 0.0)
                bary[s:e, 1] = np.where(hit, v, 0.0)

            parallel_chunks(n, CHUNK_RAYS, work)
        hit = tri >= 0
        normal = np.zeros((n, 3), dtype=np.float64)
        position = np.zeros((n, 3), dtype=np.float64)
        if hit.any():
            # The hit triangles' corners alone, in float64 (Embree's Ng, by the winding): converting
            # or reading every vertex and face normal of a dense mesh for a few thousand rays cost more than
            # tracing them, and left the caches cold for the AO rays that follow.
            corners = self.vertices[self.faces[tri[hit]]].astype(np.float64)  # (H, 3, 3)
            normal[hit] = _corner_normals(corners)
            u, v = bary[hit, 0:1], bary[hit, 1:2]
            position[hit] = (1.0 - u - v) * corners[:, 0] + u * corners[:, 1] + v * corners[:, 2]
        return t, tri, normal, position

    def interpolate(self, values: np.ndarray, points: np.ndarray, tri: np.ndarray) -> np.ndarray:
        """Per-vertex ``values`` (V, k) interpolated at hit ``points`` (N, 3) on triangles ``tri`` (N,), by the
        barycentric weights of each point in its triangle (float64)."""
        f = self.faces[tri]
        a, b, c = (self.vertices[f[:, k]].astype(np.float64) for k in range(3))
        v0, v1, v2 = b - a, c - a, np.asarray(points, dtype=np.float64) - a
        d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
        d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
        den = d00 * d11 - d01 * d01
        bv = (d11 * d20 - d01 * d21) / den
        bw = (d00 * d21 - d01 * d20) / den
        weights = np.stack([1 - bv - bw, bv, bw], axis=1)
        return (np.asarray(values, dtype=np.float64)[f] * weights[:, :, None]).sum(1)

    def first_hit(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Closest hit per ray. (N,3) origins and directions (any non-zero length) ->
        t (N,) float32 distance along the normalised direction, inf on a miss; tri (N,) int64, -1 on a miss;
        geometric unit normal (N,3) float32 of the hit triangle by its winding (zeros on a miss), not flipped.
        """
        t, tri, normal, _ = self._first_hit_full(origins, directions)
        return t, tri, normal.astype(np.float32)

    # -- ambient occlusion ----------------------------------------------------------------------------

    def ambient_occlusion(
        self,
        points: np.ndarray,
        normals: np.ndarray,
        radius: float,
        rays: int,
        seed: int = 0,
        *,
        point_ids: np.ndarray | None = None,
        bent: bool = False,
        part: tuple[int, int] | None = None,
        grid_width: int | None = None,
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """(N,) float32 AO in [0, 1] at surface points with (not necessarily unit) normals: the fraction of
        ``rays`` cosine-distributed, stratified directions with no geometry within ``radius``.
        Each point's pattern is keyed on (seed, point id); ids default to 0..N-1. reference_ao passes pixel
        indices, so a pixel keeps its pattern whatever other pixels hit. Deterministic in all inputs.
        ``grid_width``: the ids are pixels of a row-major grid that wide, whose patterns then interleave across
        neighbouring pixels (ray_pattern.screen_randoms: rtao's pixels) instead of the hash's white noise.

        ``part`` (start, stop): trace only the directions start .. stop - 1 of the ``rays``-direction
        pattern in its progressive order (:func:`ray_pattern.progressive_order`), and return the open fraction of
        those; the parts of one point together trace its whole pattern, ray for ray (not with ``bent``).

        ``bent``: also return (N, 3) float32 bent normals (world space, not normalised): the mean unoccluded
        direction E[w V] = E[w] - E[w (1 - V)], the first term exact (2/3 n) and the second the occluded
        rays' directions summed / rays, so an open point's bent normal is its normal exactly."""
        prepared = self.prepare(points, normals, seed, point_ids=point_ids, grid_width=grid_width)
        return self.occlusion(prepared, radius, rays, part=part, bent=bent)

    def prepare(
        self,
        points: np.ndarray,
        normals: np.ndarray,
        seed: int = 0,
        *,
        point_ids: np.ndarray | None = None,
        grid_width: int | None = None,
    ) -> AOPoints:
        """Points checked, their normals as unit rows and each point's random shift and rotation made, once for
        every :meth:`occlusion` part that traces them (see :meth:`ambient_occlusion` for the arguments)."""
        p = np.ascontiguousarray(_points(points, "points", finite=False))
        n_pts = len(p)
        nrm = np.ascontiguousarray(normals, dtype=np.float64)
        if nrm.shape != p.shape:
            raise ValueError("points and normals must have the same shape")
        ids = np.arange(n_pts) if point_ids is None else np.asarray(point_ids)
        if ids.shape != (n_pts,) or not np.issubdtype(ids.dtype, np.integer):
            raise ValueError("point_ids must be (N,) integers")
        n_rows = np.empty((3, n_pts))
        shift, angle, cos_a, sin_a = (np.empty(n_pts, np.float32) for _ in range(4))
        ids64 = ids.astype(np.int64, copy=False)
        if grid_width is not None and (grid_width < 1 or (len(ids64) and ids64.min() < 0)):
            raise ValueError("grid_width must be >= 1 and the ids pixels of the grid (>= 0)")
        if grid_width is None:
            randoms = functools.partial(ray_kernels.point_randoms, ids64, ray_pattern.seed_key(seed))
        else:
            randoms = functools.partial(ray_kernels.screen_randoms, ids64, grid_width, *ray_pattern.screen_terms(seed))
        flags: list[int] = []

        def work(s: int, e: int) -> None:
            flags.append(ray_kernels.unit_rows(p, nrm, s, e, n_rows))  # checks both, in the chunks
            randoms(s, e, shift, angle)
            # sin/cos by NumPy (vectorised float32), not in the kernel: libm's would differ in the last bit
            np.cos(angle[s:e], out=cos_a[s:e])
            np.sin(angle[s:e], out=sin_a[s:e])

        parallel_chunks(n_pts, CHUNK_RAYS, work)
        if 1 in flags:
            raise ValueError("points must be finite")
        if 2 in flags:
            raise ValueError("normals must be finite and non-zero")
        return AOPoints(p, n_rows, shift, cos_a, sin_a)

    def occlusion(
        self,
        prepared: AOPoints,
        radius: float,
        rays: int,
        *,
        part: tuple[int, int] | None = None,
        index: np.ndarray | None = None,
        bent: bool = False,
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """:meth:`ambient_occlusion` of prepared points, or of the points ``index`` (K,) picks of them (AO in the
        index's order): the phased trace's second part traces the first part's arrays in place."""
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError("radius must be finite and > 0")
        rays = int(rays)
        if rays < 1:
            raise ValueError("rays must be >= 1")
        if bent and (part is not None or index is not None):
            raise ValueError("part and index are not for bent normals: they trace every point's whole pattern")
        pts = prepared
        sel = np.zeros(0, np.int64) if index is None else np.ascontiguousarray(index, dtype=np.int64)
        if len(sel) and (sel.min() < 0 or sel.max() >= len(pts.points)):
            raise ValueError("index out of range")
        n_pts = len(pts.points) if index is None else len(sel)
        ao = np.ones(n_pts, dtype=np.float32)
        bent_out = (2.0 / 3.0 * pts.normal_rows.T).astype(np.float32) if bent else None
        if self._scene is None or n_pts == 0:
            return (ao, bent_out) if bent_out is not None else ao  # nothing to hit
        scene = self._scene
        base_u, cos_phi, sin_phi = ray_pattern.hammersley_disk(rays)
        if part is not None:
            start, stop = part
            if not 0 <= start < stop <= rays:
                raise ValueError(f"part must be 0 <= start < stop <= rays ({rays}); got {part}")
            take = ray_pattern.progressive_order(rays)[start:stop]
            base_u, cos_phi, sin_phi = (np.ascontiguousarray(a[take]) for a in (base_u, cos_phi, sin_phi))
            rays = stop - start
        chunk = max(1, min(CHUNK_RAYS // rays, n_pts))
        # tfar is only read by Embree: one array for every chunk and thread.
        tfar = np.full(chunk * rays, radius, dtype=np.float32)
        args = (pts.points, pts.normal_rows, self.epsilon, pts.shift, pts.cos_a, pts.sin_a, base_u, cos_phi, sin_phi)

        # The fused loop, unless bent normals need every ray's direction (or a caller swapped the scene).
        native = scene if isinstance(scene, embree_native.NativeScene) and bent_out is None else None

        def work(s: int, e: int) -> None:
            if native is not None:
                # Made, traced and counted in one compiled loop, a few points at a time (embree_native).
                native.occlusion_ao(*args, radius, s, e, sel, ao)
                return
            m = (e - s) * rays
            orig, dirs = _BUFFERS.get(m)
            # Origins off the surface along the normal (self-hit avoidance), in float64 before the float32 cast.
            ray_kernels.occlusion_rays(*args, s, e, sel, orig, dirs)
            hits = scene.run(orig, dirs, query="OCCLUDED", dists=tfar[:m])
            ray_kernels.open_fraction(hits, rays, ao, s)
            if bent_out is not None:
                # Minus the occluded rays' mean direction (world space, as traced): one batched
                # (1, rays) @ (rays, 3) product a point.
                occluded = (hits >= 0).astype(np.float32).reshape(e - s, 1, rays)
                bent_out[s:e] -= np.matmul(occluded, dirs.reshape(e - s, rays, 3))[:, 0] / np.float32(rays)

        parallel_chunks(n_pts, chunk, work)
        return (ao, bent_out) if bent_out is not None else ao


def _corner_normals(tri: np.ndarray) -> np.ndarray:
    """(F, 3) unit normals (v1-v0) x (v2-v0) of triangles' float64 corners (F, 3, 3); zero where degenerate."""
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(cross, axis=1, keepdims=True)
    return np.divide(cross, length, out=np.zeros_like(cross), where=length > 0)


def camera_facing(normals: np.ndarray, view_dirs: np.ndarray) -> np.ndarray:
    """Flip each normal to face against its ray direction (towards the camera): n if n·d <= 0 else -n."""
    n = np.asarray(normals)
    d = np.asarray(view_dirs)
    flip = np.einsum("ij,ij->i", n.astype(np.float64), d.astype(np.float64)) > 0.0
    return np.where(flip[:, None], -n, n)


def primary_hits(
    tracer: Tracer, origins: np.ndarray, directions: np.ndarray, hidden_from: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The surface each primary ray sees: t (N,) float32 (inf on a miss), tri (N,) int64 (-1 on a miss),
    the geometric unit normal turned towards the camera (N,3) float64 (zeros on a miss) and the hit position
    (N,3) float64, rebuilt from barycentrics. ``hidden_from``: triangles from this index on are not seen (an
    occluder-only plane: a ray that meets it goes on through it, once)."""
    t, tri, normal, position = tracer._first_hit_full(origins, directions)
    if hidden_from is not None and np.any(tri >= hidden_from):
        through = np.flatnonzero(tri >= hidden_from)
        unit = _unit(np.asarray(directions, dtype=np.float64)[through], "directions")
        # Restart just past the hidden surface; t stays the distance from the original origin.
        start = position[through] + (BACKSTEP * tracer.epsilon) * unit
        t2, tri2, normal2, position2 = tracer._first_hit_full(start, unit)
        travelled = np.linalg.norm(start - np.asarray(origins, dtype=np.float64)[through], axis=1)
        t[through] = np.where(tri2 >= 0, t2 + travelled, np.inf).astype(np.float32)
        tri[through], normal[through], position[through] = tri2, normal2, position2
    normal = camera_facing(normal, np.asarray(directions, dtype=np.float64))
    return t, tri, normal, position


def reference_ao(
    tracer: Tracer,
    origins: np.ndarray,
    directions: np.ndarray,
    radius: float,
    rays: int = 256,
    seed: int = 0,
    *,
    hidden_from: int | None = None,
    bent: bool = False,
) -> dict[str, np.ndarray]:
    """Ground-truth AO image data for one primary ray per pixel (centre): first hit, geometric normal turned
    towards the camera, then ambient_occlusion at the hit.
    Returns 'ao' (N,) float32 (1.0 on a miss), 'hit' (N,) bool, 't' (N,) float32 (inf on a miss),
    'normal' (N,3) float32 (zeros on a miss), 'position' (N,3) float32 (zeros on a miss); with ``bent``,
    'bent' (N,3) float32 world-space bent normals (ambient_occlusion's, not normalised; zeros on a miss).
    ``hidden_from``: triangles from this index on occlude AO rays but are not seen by primary rays (an
    occluder-only plane: a ray that meets it goes on through it, once)."""
    t, tri, normal, position = primary_hits(tracer, origins, directions, hidden_from)
    hit = tri >= 0
    ao = np.ones(len(t), dtype=np.float32)
    bent_out = np.zeros((len(t), 3), dtype=np.float32) if bent else None
    if hit.any():
        # The AO origin steps back along the primary ray (towards the camera) as well as off the surface along
        # its normal (in ambient_occlusion). A pixel centre can land exactly on a concave edge or at the foot of
        # another surface (a T-junction): the hit then also lies on that other surface's plane, the normal
        # offset leaves the origin on it, and Embree reports hits at t ~ 0 on it for rays leaving it as well as
        # for rays entering it: AO 0, the one-pixel black lines along the edges of a symmetric view. The
        # primary ray's segment before the hit is free of geometry (it is how the camera sees the point), so a
        # step back along it puts the origin in free space, strictly on the visible side of every surface
        # through the hit point. The step (BACKSTEP x the self-hit offset) moves the origin by a few millionths
        # of the scene's size, far below any AO radius.
        unit = _unit(directions, "directions")[hit]
        origin = position[hit] - (BACKSTEP * tracer.epsilon) * unit
        got = tracer.ambient_occlusion(
            origin, normal[hit], radius, rays, seed, point_ids=np.flatnonzero(hit), bent=bent
        )
        if bent_out is not None:
            ao[hit], bent_out[hit] = got
        else:
            ao[hit] = got
    out = {
        "ao": ao,
        "hit": hit,
        "t": t,
        "normal": normal.astype(np.float32),
        "position": position.astype(np.float32),
    }
    if bent_out is not None:
        out["bent"] = bent_out
    return out
