"""AO methods computed on the CPU (Embree, service/render/raytrace.py), registered into a worker's Pipeline.

- ``rtao``: the reference's estimator at a few rays a pixel, from the surface the rasteriser put in each
  pixel: the pixel's ray at the rasteriser's float view depth, and the AO rays leave about that triangle's
  own normal (from the position's screen derivatives), as the reference's do about its geometric normal;
  both come from a target of the G-buffer pass (job.RasterSurface). Rebuilding instead from the packed
  G-buffer's 16-bit depth and 8-bit interpolated normals capped it (bench views, 256 rays, 256²: suzanne
  26.6 dB, of which 16 dB came from the smooth normals; the nearest depth cluster of docs/stability.md, RMSE
  0.11, from the depth steps). Without that target (a caller has none) it falls back to the G-buffer. The
  pipeline then runs the a-trous filter over it.
- ``reference``: the ground truth through the API: one primary ray per pixel centre, the hit triangle's
  geometric normal turned towards the camera, many AO rays (service.render.raytrace.reference_ao).

Both trace a :class:`~service.render.raytrace.Tracer` built once per mesh and kept by mesh id, bounded like the
pipeline's own mesh cache. Kept apart from the pipeline so that it stays GL only.
"""

from __future__ import annotations

from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from functools import cache
from typing import Any

import numpy as np

from service.render import embree_hits, embree_native, packing, ray_kernels, raytrace
from service.render.embree_hits import PixelRays
from service.render.job import CpuAO, MeshData, RasterSurface, RenderJob
from service.render.methods import METHODS
from service.render.raytrace import BACKSTEP, Tracer, reference_ao
from service.scene.camera import Camera, pixel_rays_world


class TracerCache:
    """Embree scenes by mesh id, least recently used first out. rtao's are built without Embree's robust mode
    (the default's bunny frame 17% more rays a second; what it answers otherwise:
    service/render/embree_native.py); the reference method's keep it, the truth the benchmarks hold."""

    def __init__(self, size: int, robust: bool = False) -> None:
        self.size = max(int(size), 1)
        self.robust = robust
        self._tracers: OrderedDict[str, Tracer] = OrderedDict()
        self._pending: OrderedDict[str, Future[Tracer]] = OrderedDict()
        self._builder: ThreadPoolExecutor | None = None

    def prefetch(self, job: RenderJob, mesh: MeshData | None) -> None:
        """For a job a CPU method traces: start building its mesh's scene in a thread of its own, so that a
        frame's first trace of a new mesh finds Embree's BVH built beside the upload, the level of detail
        and the G-buffer rather than after them (a 1.1M-triangle scan's BVH: 0.3 s). get() takes it, or
        builds it when none is pending."""
        if mesh is None or METHODS[job.method].shader is not None:
            return
        if mesh.mesh_id in self._tracers or mesh.mesh_id in self._pending:
            return
        if self._builder is None:
            self._builder = ThreadPoolExecutor(1, thread_name_prefix="bvh")
        self._pending[mesh.mesh_id] = self._builder.submit(Tracer, mesh.vertices, mesh.faces, self.robust)
        while len(self._pending) > self.size:  # a frame that failed before its trace left one behind
            self._pending.popitem(last=False)

    def get(self, mesh: MeshData) -> Tracer:
        tracer = self._tracers.get(mesh.mesh_id)
        if tracer is not None:
            self._tracers.move_to_end(mesh.mesh_id)
            return tracer
        pending = self._pending.pop(mesh.mesh_id, None)
        tracer = pending.result() if pending is not None else Tracer(mesh.vertices, mesh.faces, self.robust)
        self._tracers[mesh.mesh_id] = tracer
        while len(self._tracers) > self.size:
            self._tracers.popitem(last=False)
        return tracer

    def __contains__(self, mesh_id: str) -> bool:
        return mesh_id in self._tracers

    def __len__(self) -> int:
        return len(self._tracers)


def _params(job: RenderJob) -> dict[str, float]:
    return {**METHODS[job.method].params, **job.params}


@cache
def _normal_table() -> np.ndarray:
    """(65536, 3) camera-space unit normals of every (R, G) byte pair, as packing.unpack_normal decodes
    them (index R | G << 8)."""
    rg = np.arange(1 << 16)
    texels = np.stack([rg & 0xFF, rg >> 8, np.zeros_like(rg), np.zeros_like(rg)], axis=1).astype(np.uint8)
    return np.ascontiguousarray(packing.unpack_normal(texels))


_ZERO_TABLE = np.zeros((1 << 16, 3))  # the view encoding decodes its normals apart


def _ray_tables(cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """camera.pixel_rays_camera's x per column and y per row (the ray at z = -1), term for term."""
    col = ((np.arange(cam.width) + 0.5) / cam.width * 2 - 1 - cam.offset[0]) / cam.scale[0]
    row = (1 - (np.arange(cam.height) + 0.5) / cam.height * 2 - cam.offset[1]) / cam.scale[1]
    return col, row


def _surface_words(gbuffer: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The packed G-buffer as one little-endian word a texel (R | G << 8 | B << 16 | A << 24; the depth code
    is B << 8 | A), which the compiled loops read, and its surface mask, from those words."""
    h, w = gbuffer.shape[:2]
    word = np.ascontiguousarray(gbuffer).view("<u4").reshape(h, w)
    return word, ((word >> 8) & 0xFF00 | (word >> 24)) != packing.BACKGROUND_CODE


def gbuffer_surface(
    job: RenderJob, gbuffer: np.ndarray, lift: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mask (H,W), world positions (moved ``lift`` along their normals) and world unit normals (M,3) of the
    surface pixels of a packed G-buffer (row 0 at the top): the values that packing.reconstruct_positions
    and unpack_normal_encoded rebuild (the same expressions, bit for bit), for the surface pixels only,
    from per-column, per-row and per-byte-pair tables, in one compiled loop (ray_kernels.surface_points):
    the whole-image NumPy decode cost ~10 ms at 256², a third of the traced pass at 8 rays; this ~1 ms."""
    cam = job.camera
    if cam.orthographic:
        # Parallel rays: the compiled decode below rebuilds along the perspective frustum's rays, so an
        # orthographic view takes the NumPy twin's whole-image decode.
        mask = packing.unpack_mask(gbuffer)
        pos = packing.reconstruct_positions(gbuffer, cam.far, cam.scale, cam.offset, True)[mask]
        to_eye = None
        if job.normal_encoding == "view":
            to_eye = packing.pixel_to_eye(cam.width, cam.height, cam.scale, cam.offset, True)
        nrm = packing.unpack_normal_encoded(gbuffer, job.normal_encoding, to_eye)[mask]
        c2w = cam.camera_to_world
        rot_t = np.ascontiguousarray(c2w[:3, :3].T)  # contiguous: see camera.fit_near_far
        world_n = nrm @ rot_t
        return mask, pos @ rot_t + c2w[:3, 3] + lift * world_n, world_n
    h, w = gbuffer.shape[:2]
    word, mask = _surface_words(gbuffer)
    # packing.view_rays * far, term for term, as column and row tables
    col_ray, row_ray = (r * cam.far for r in _ray_tables(cam))
    c2w = cam.camera_to_world
    rot, t = np.ascontiguousarray(c2w[:3, :3]), np.ascontiguousarray(c2w[:3, 3])
    count = int(np.count_nonzero(mask))
    points, normals = np.empty((count, 3)), np.empty((count, 3))
    if job.normal_encoding == "view":
        ray_kernels.surface_points(word, col_ray, row_ray, cam.far, rot, t, _ZERO_TABLE, 0.0, points, normals)
        rows, cols = np.nonzero(mask)
        to_eye = packing.pixel_to_eye(w, h, cam.scale, cam.offset)[rows, cols]
        n = packing.unpack_normal_view(gbuffer[rows, cols], to_eye)
        normals = np.stack([rot[i, 0] * n[:, 0] + rot[i, 1] * n[:, 1] + rot[i, 2] * n[:, 2] for i in range(3)], 1)
        points += lift * normals
    else:
        table = _normal_table()
        ray_kernels.surface_points(word, col_ray, row_ray, cam.far, rot, t, table, lift, points, normals)
    return mask, points, normals


def _with_bent(
    job: RenderJob,
    ao: np.ndarray,
    bent_world: np.ndarray | None,
    mask: np.ndarray,
    rays: int,
    guide: np.ndarray | None = None,
) -> CpuAO:
    """AO, with (H,W,3) camera-space bent normals when the job asks for them."""
    if not job.bent_normal:
        return CpuAO(ao, None, rays, guide)
    out = np.zeros((*ao.shape, 3), dtype=np.float32)
    if bent_world is not None:
        # float32 on both sides: a float32 @ float64 product takes numpy's slow mixed path (41 ms at 512²).
        rot = np.ascontiguousarray(job.camera.view[:3, :3].T, dtype=np.float32)
        out[mask] = np.asarray(bent_world, dtype=np.float32) @ rot
    return CpuAO(ao, out, rays, guide)


# rtao's phased trace: a first part of each pixel's rays everywhere, the rest only where some pixel of a window
# about it saw an occluder in its first part; elsewhere the neighbourhood is open and the pixel keeps the
# first part's answer (1). The parts are of one pattern (ray_pattern.progressive_order), so a pixel traced in
# both gets its whole pattern, ray for ray what one trace gives. The first part is a quarter of the rays,
# and the window the smallest odd square holding DECISION_RAYS first-part rays (4 rays: 1 ray, 11 x 11;
# 8: 2, 7 x 7; 16: 4, 5 x 5; 32: 8, 5 x 5). Measured on the bench views (54 at 256², against the
# 512-ray truth; pooled PSNR training / held-out, then the share of rays traced):
#   at half resolution: 4 rays 34.37 / 33.54 -> 34.37 / 33.54 dB at 0.53; 8 rays 36.07 / 35.54 -> 36.07 /
#   35.51 at 0.50; 16 rays 37.43 / 37.28 -> 37.43 / 37.27 at 0.49; 32 rays 38.42 / 38.67 -> 38.43 / 38.67
#   at 0.50; at full resolution: 4 rays 37.77 / 36.85 -> 37.78 / 36.85 at 0.50; 8 rays 39.62 / 38.90 ->
#   39.63 / 38.90 at 0.48; 16 rays 41.43 / 40.97 -> 41.44 / 40.96 at 0.48.
# Fewer decision rays cost accuracy (16 rays, first 4 in 3 x 3, 36 rays: -0.15 dB held-out; 8 rays, first 2
# in 5 x 5: -0.06), a first half more rays (16 rays, first 8: 0.67 of the rays for the same accuracy).
# 65% of the bench views' surface pixels lie in a 3 x 3 neighbourhood open to 512 rays (the Cornell box's
# wide view 4%, the fandisk's tight ones 90-94%): those rays told nothing.
FIRST_PART = 4  # the first part: rays // FIRST_PART, at least 1
DECISION_RAYS = 96  # first-part rays in the window that decides
MIN_PHASED_RAYS = 4  # fewer rays: one trace


def phase_plan(rays: int) -> tuple[int, int] | None:
    """(rays of the first part, the window's side), or None where the rays are traced in one part."""
    if rays < MIN_PHASED_RAYS:
        return None
    first = max(1, rays // FIRST_PART)
    side = 3
    while first * side * side < DECISION_RAYS:
        side += 2
    return first, side


def phased_ao(
    tracer: Tracer,
    mask: np.ndarray,
    points: np.ndarray,
    normals: np.ndarray,
    radius: float,
    rays: int,
    seed: int,
) -> tuple[np.ndarray, int]:
    """(M,) float32 AO of the surface pixels of ``mask`` (H,W) at ``points``/``normals`` (M,3), in row-major
    order, from the phased trace (above), and the rays traced."""
    ids = np.flatnonzero(mask)
    plan = phase_plan(rays)
    prepared = tracer.prepare(points, normals, seed, point_ids=ids, grid_width=mask.shape[1])
    if plan is None:
        return tracer.occlusion(prepared, radius, rays), len(ids) * rays
    first, side = plan
    got = tracer.occlusion(prepared, radius, rays, part=(0, first))
    need = np.empty(len(ids), np.int64)
    need = need[: ray_kernels.window_need(mask, got, side, need)]
    if not len(need):
        return got, len(ids) * first
    # The second part reads the prepared arrays through the index: a gathered copy, checked and given its
    # randoms again, cost 2-3 ms serial at 65-190k points (cornell 256², bunny 512²).
    rest = tracer.occlusion(prepared, radius, rays, part=(first, rays), index=need)
    # Open rays counted, not fractions added: the parts' fractions are k / n in float32.
    open_rays = np.rint(got[need] * first) + np.rint(rest * (rays - first))
    got[need] = (open_rays / rays).astype(np.float32)
    return got, len(ids) * first + len(need) * (rays - first)


def raster_points(
    job: RenderJob, gbuffer: np.ndarray, surface: RasterSurface, backstep: float, lift: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mask (H,W), world points and unit normals (M,3) of the G-buffer's surface pixels from ``surface``: the
    pixel centre's ray at the float depth, stepped back ``backstep`` along the ray (the reference steps back
    from its hit, so that a point on a concave edge leaves the other face's plane), then ``lift`` along the
    triangle's own normal. One compiled loop (ray_kernels.depth_points)."""
    cam = job.camera
    word, mask = _surface_words(gbuffer)
    col_ray, row_ray = _ray_tables(cam)
    c2w = cam.camera_to_world
    rot, t = np.ascontiguousarray(c2w[:3, :3]), np.ascontiguousarray(c2w[:3, 3])
    count = int(np.count_nonzero(mask))
    points, normals = np.empty((count, 3)), np.empty((count, 3))
    # (contiguous, as the kernel was compiled for at start: ray_kernels.warm_up)
    depth, code = np.ascontiguousarray(surface.depth), np.ascontiguousarray(surface.normal_code)
    ortho = bool(cam.orthographic)
    ray_kernels.depth_points(word, depth, code, col_ray, row_ray, ortho, rot, t, backstep, lift, points, normals)
    return mask, points, normals


def camera_points(
    tracer: Tracer, pixels: np.ndarray, rays: PixelRays, backstep: float, lift: float, vertex_normals: Any = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """The surface each pixel's primary ray meets, as an AO origin: for pixel indices ``pixels`` (row-major,
    ``rays.width`` wide), the ray through the pixel centre, its hit stepped back ``backstep`` along the ray
    and lifted ``lift`` along the triangle's normal turned towards the camera. Returns points (N,3), those
    normals (N,3), both float64, hit (N,) bool (where False the row is undefined) and, given the mesh's
    per-vertex normals, those interpolated at the hit, unit and facing the camera as the G-buffer's are
    (else None). One compiled loop a chunk where Embree is called directly
    (embree_hits.camera_surface_points); else :func:`camera_points_numpy`, its twin."""
    scene = tracer.native
    if scene is None:
        return camera_points_numpy(tracer, pixels, rays, backstep, lift, vertex_normals)
    n = len(pixels)
    points, normals, hit = np.empty((n, 3)), np.empty((n, 3)), np.zeros(n, dtype=bool)
    vn = np.ascontiguousarray(np.zeros((0, 3)) if vertex_normals is None else vertex_normals, dtype=np.float32)
    smooth = np.empty((n if len(vn) else 0, 3))
    px = np.ascontiguousarray(pixels, dtype=np.int64)
    f64 = [np.ascontiguousarray(a, dtype=np.float64) for a in (rays.col, rays.row, rays.rot, rays.t)]
    rays = PixelRays(rays.width, f64[0], f64[1], bool(rays.orthographic), f64[2], f64[3])

    def work(s: int, e: int) -> None:
        out = points[s:e], normals[s:e], hit[s:e], smooth[s:e] if len(vn) else smooth
        embree_hits.surface_points(scene, px[s:e], rays, backstep, lift, vn, out)

    raytrace.parallel_chunks(n, raytrace.CHUNK_RAYS, work)
    return points, normals, hit, smooth if len(vn) else None


def camera_points_numpy(
    tracer: Tracer, pixels: np.ndarray, rays: PixelRays, backstep: float, lift: float, vertex_normals: Any = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """:func:`camera_points` in NumPy (its twin, and the path without native Embree): the pixels' rays,
    raytrace.primary_hits, then the step back and the lift."""
    rows, cols = np.divmod(np.asarray(pixels, dtype=np.int64), rays.width)
    x, y = np.asarray(rays.col, dtype=np.float64)[cols], np.asarray(rays.row, dtype=np.float64)[rows]
    rot = np.asarray(rays.rot, dtype=np.float64)
    rot_t = np.ascontiguousarray(rot.T)  # (see traced_guide)
    if rays.orthographic:
        origins = np.stack([x, y, np.zeros_like(x)], axis=1) @ rot_t + rays.t
        dirs = np.broadcast_to(-rot[:, 2], origins.shape)
    else:
        dirs = np.stack([x, y, -np.ones_like(x)], axis=1) @ rot_t
        origins = np.broadcast_to(np.asarray(rays.t, dtype=np.float64), dirs.shape)
    dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    _, tri, normal, position = raytrace.primary_hits(tracer, origins, dirs)
    hit = tri >= 0
    smooth = None
    if vertex_normals is not None:
        smooth = normal.copy()
        if hit.any():
            s = tracer.interpolate(np.asarray(vertex_normals, dtype=np.float32), position[hit], tri[hit])
            length = np.linalg.norm(s, axis=1, keepdims=True)
            s = np.where(length > 1e-6, s / np.maximum(length, 1e-300), normal[hit])
            smooth[hit] = raytrace.camera_facing(s, dirs[hit])
    return position - backstep * dirs + lift * normal, normal, hit, smooth


def traced_points(
    job: RenderJob,
    gbuffer: np.ndarray,
    tracer: Tracer,
    backstep: float,
    lift: float,
    vertex_normals: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Mask (H,W), world points and unit normals (M,3) of the G-buffer's surface pixels, found by the pixel
    centre's primary ray against the traced (full) mesh, as the reference finds its own
    (:func:`camera_points`): the hit stepped back ``backstep`` along the ray, then ``lift`` along the hit
    triangle's normal turned towards the camera. For a G-buffer drawn from a level of detail, whose surface
    is not the traced mesh's (a point rebuilt on it may lie inside the true one and read as occluded). A
    pixel whose ray misses the mesh (a level's silhouette a little wider than the mesh's) leaves the mask: it
    stays open, as the reference's misses do. Also the mesh's ``vertex_normals`` interpolated at the hits
    (what its G-buffer would hold), when given."""
    cam = job.camera
    _, mask = _surface_words(gbuffer)
    pixels = np.flatnonzero(mask)
    col_ray, row_ray = _ray_tables(cam)
    c2w = cam.camera_to_world
    rays = PixelRays(gbuffer.shape[1], col_ray, row_ray, bool(cam.orthographic), c2w[:3, :3], c2w[:3, 3])
    points, normals, hit, smooth = camera_points(tracer, pixels, rays, backstep, lift, vertex_normals)
    mask.flat[pixels[~hit]] = False
    return mask, points[hit], normals[hit], None if smooth is None else smooth[hit]


def traced_guide(
    job: RenderJob, gbuffer: np.ndarray, mask: np.ndarray, points: np.ndarray, normals: np.ndarray
) -> np.ndarray:
    """The packed G-buffer with the traced surface in place of the drawn level's where a ray hit: the depth
    of the points and the mesh's normals there, as its own G-buffer would hold them, which the denoiser's
    weights then read (the level's own, faceted at lod.LEVEL_CREASE_DEG, kept its a-trous from averaging
    across their edges)."""
    cam = job.camera
    c2w = cam.camera_to_world
    # contiguous: a strided right-hand side sends the product to OpenBLAS's threaded path (camera.fit_near_far)
    rot, t = np.ascontiguousarray(c2w[:3, :3]), c2w[:3, 3]
    depth = (t - points) @ rot[:, 2]  # view depth, along -z
    n_cam = normals @ rot
    guide = gbuffer.copy()
    if job.normal_encoding == "view":
        rows, cols = np.nonzero(mask)
        to_eye = packing.pixel_to_eye(cam.width, cam.height, cam.scale, cam.offset, cam.orthographic)[rows, cols]
        guide[mask] = packing.pack_view(n_cam, depth, cam.far, to_eye)
    else:
        guide[mask] = packing.pack(n_cam, depth, cam.far)
    return guide


def rtao(
    tracers: TracerCache,
    job: RenderJob,
    gbuffer: np.ndarray,
    mesh: MeshData | None,
    surface: RasterSurface | None = None,
    level: int = 0,
) -> CpuAO:
    """``level``: the level of detail the G-buffer was drawn from (render/lod.py); above 0 the points come
    from primary rays against the full mesh (:func:`traced_points`), else from ``surface`` when given."""
    if mesh is None:
        raise RuntimeError("rtao needs the mesh arrays")
    h, w = gbuffer.shape[:2]
    ao = np.ones((h, w), dtype=np.float32)
    tracer = tracers.get(mesh)
    offset = float(_params(job)["offset"]) * job.radius
    guide = None
    if level > 0:
        mask, points, normals, smooth = traced_points(
            job, gbuffer, tracer, BACKSTEP * tracer.epsilon, offset, mesh.normals
        )
        guide = traced_guide(job, gbuffer, mask, points, normals if smooth is None else smooth)
    elif surface is None:
        # Rebuilt from the G-buffer, a point is lifted off the surface along the normal by the tuned offset
        # plus one depth quantum, the most the 16-bit depth leaves a rebuilt point behind the surface (a
        # point below it sees its own surface from behind and reads as occluded).
        mask, points, normals = gbuffer_surface(job, gbuffer, offset + job.camera.far / packing.DEPTH_LEVELS)
    else:
        mask, points, normals = raster_points(job, gbuffer, surface, BACKSTEP * tracer.epsilon, offset)
    if not mask.any():
        return _with_bent(job, ao, None, mask, 0, guide)
    if job.bent_normal:  # every direction's answer sums into the bent normal: one trace
        ids = np.flatnonzero(mask)
        ao[mask], bent = tracer.ambient_occlusion(
            points, normals, job.radius, job.samples, seed=job.seed, point_ids=ids, bent=True, grid_width=mask.shape[1]
        )
        return _with_bent(job, ao, bent, mask, len(ids) * job.samples, guide)
    ao[mask], traced = phased_ao(tracer, mask, points, normals, job.radius, job.samples, job.seed)
    return CpuAO(ao, None, traced, guide)


def reference(
    tracers: TracerCache,
    job: RenderJob,
    gbuffer: np.ndarray,
    mesh: MeshData | None,
    surface: RasterSurface | None = None,
) -> CpuAO:
    if mesh is None:
        raise RuntimeError("reference needs the mesh arrays")
    cam = job.camera
    origins, dirs = pixel_rays_world(cam)
    hidden_from = len(mesh.faces) - mesh.hidden_faces if mesh.hidden_faces else None
    ref = reference_ao(
        tracers.get(mesh),
        origins,
        dirs,
        job.radius,
        job.samples,
        job.seed,
        hidden_from=hidden_from,
        bent=job.bent_normal,
    )
    # Aligned with the G-buffer the other outputs come from: its background is open.
    mask = packing.unpack_mask(gbuffer)
    ao = np.where(mask, ref["ao"].reshape(cam.height, cam.width), np.float32(1.0))
    bent = ref["bent"].reshape(cam.height, cam.width, 3)[mask] if job.bent_normal else None
    return _with_bent(job, ao, bent, mask, int(np.count_nonzero(ref["hit"])) * job.samples)


def register_cpu_methods(pipeline: Any) -> None:
    ray_kernels.warm_up()  # compile or load the kernels now, not in the first rtao request
    embree_native.warm_up()
    embree_hits.warm_up()
    size = getattr(pipeline, "mesh_cache_size", 8)
    # Each CPU method's scenes, in the mode it traces in (TracerCache): the reference keeps robust mode.
    caches = {"rtao": TracerCache(size), "reference": TracerCache(size, robust=True)}

    def prefetch(job: RenderJob, mesh: MeshData | None) -> None:
        if job.method in caches:
            caches[job.method].prefetch(job, mesh)

    pipeline.prefetch_tracer = prefetch
    pipeline.cpu_methods["rtao"] = lambda job, gbuf, mesh, surface=None, level=0: rtao(
        caches["rtao"], job, gbuf, mesh, surface, level
    )
    # (the reference always rasterises the full mesh: plan.py draws it no level)
    pipeline.cpu_methods["reference"] = lambda job, gbuf, mesh, surface=None, level=0: reference(
        caches["reference"], job, gbuf, mesh, surface
    )
