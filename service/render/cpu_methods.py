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
from functools import cache
from typing import Any

import numpy as np

from service.render import embree_native, packing, ray_kernels
from service.render.job import MeshData, RasterSurface, RenderJob
from service.render.methods import METHODS
from service.render.raytrace import BACKSTEP, Tracer, reference_ao
from service.scene.camera import Camera, pixel_rays_world


class TracerCache:
    """Embree scenes by mesh id, least recently used first out."""

    def __init__(self, size: int) -> None:
        self.size = max(int(size), 1)
        self._tracers: OrderedDict[str, Tracer] = OrderedDict()

    def get(self, mesh: MeshData) -> Tracer:
        tracer = self._tracers.get(mesh.mesh_id)
        if tracer is not None:
            self._tracers.move_to_end(mesh.mesh_id)
            return tracer
        tracer = Tracer(mesh.vertices, mesh.faces)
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
    # One little-endian word a texel: R | G << 8 | B << 16 | A << 24; the depth code is B << 8 | A.
    word = np.ascontiguousarray(gbuffer).view("<u4").reshape(h, w)
    mask = ((word >> 8) & 0xFF00 | (word >> 24)) != packing.BACKGROUND_CODE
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


CpuResult = np.ndarray | tuple[np.ndarray, np.ndarray]


def _with_bent(job: RenderJob, ao: np.ndarray, bent_world: np.ndarray | None, mask: np.ndarray) -> CpuResult:
    """AO alone, or (AO, (H,W,3) camera-space bent normals) when the job asks for bent normals."""
    if not job.bent_normal:
        return ao
    out = np.zeros((*ao.shape, 3), dtype=np.float32)
    if bent_world is not None:
        # float32 on both sides: a float32 @ float64 product takes numpy's slow mixed path (41 ms at 512²).
        rot = np.ascontiguousarray(job.camera.view[:3, :3].T, dtype=np.float32)
        out[mask] = np.asarray(bent_world, dtype=np.float32) @ rot
    return ao, out


def raster_points(
    job: RenderJob, gbuffer: np.ndarray, surface: RasterSurface, backstep: float, lift: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mask (H,W), world points and unit normals (M,3) of the G-buffer's surface pixels from ``surface``: the
    pixel centre's ray at the float depth, stepped back ``backstep`` along the ray (the reference steps back
    from its hit, so that a point on a concave edge leaves the other face's plane), then ``lift`` along the
    triangle's own normal. One compiled loop (ray_kernels.depth_points)."""
    cam = job.camera
    h, w = gbuffer.shape[:2]
    word = np.ascontiguousarray(gbuffer).view("<u4").reshape(h, w)
    mask = ((word >> 8) & 0xFF00 | (word >> 24)) != packing.BACKGROUND_CODE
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


def rtao(
    tracers: TracerCache,
    job: RenderJob,
    gbuffer: np.ndarray,
    mesh: MeshData | None,
    surface: RasterSurface | None = None,
) -> CpuResult:
    if mesh is None:
        raise RuntimeError("rtao needs the mesh arrays")
    h, w = gbuffer.shape[:2]
    ao = np.ones((h, w), dtype=np.float32)
    tracer = tracers.get(mesh)
    offset = float(_params(job)["offset"]) * job.radius
    if surface is None:
        # Rebuilt from the G-buffer, a point is lifted off the surface along the normal by the tuned offset
        # plus one depth quantum, the most the 16-bit depth leaves a rebuilt point behind the surface (a
        # point below it sees its own surface from behind and reads as occluded).
        mask, points, normals = gbuffer_surface(job, gbuffer, offset + job.camera.far / packing.DEPTH_LEVELS)
    else:
        mask, points, normals = raster_points(job, gbuffer, surface, BACKSTEP * tracer.epsilon, offset)
    if not mask.any():
        return _with_bent(job, ao, None, mask)
    got = tracer.ambient_occlusion(
        points,
        normals,
        job.radius,
        job.samples,
        seed=job.seed,
        point_ids=np.flatnonzero(mask),
        bent=job.bent_normal,
    )
    if job.bent_normal:
        ao[mask], bent = got
        return _with_bent(job, ao, bent, mask)
    ao[mask] = got
    return ao


def reference(
    tracers: TracerCache,
    job: RenderJob,
    gbuffer: np.ndarray,
    mesh: MeshData | None,
    surface: RasterSurface | None = None,
) -> CpuResult:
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
    return _with_bent(job, ao, bent, mask)


def register_cpu_methods(pipeline: Any) -> None:
    ray_kernels.warm_up()  # compile or load the kernels now, not in the first rtao request
    embree_native.warm_up()
    tracers = TracerCache(getattr(pipeline, "mesh_cache_size", 8))
    pipeline.cpu_methods["rtao"] = lambda job, gbuf, mesh, surface=None: rtao(tracers, job, gbuf, mesh, surface)
    pipeline.cpu_methods["reference"] = lambda job, gbuf, mesh, surface=None: reference(
        tracers, job, gbuf, mesh, surface
    )
