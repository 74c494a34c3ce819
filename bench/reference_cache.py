"""Ray-traced reference AO images, cached on disk under .cache/reference/ (git-ignored).

The key is a hash of everything that determines a reference: the geometry's bytes, the camera (view and
projection matrices, size), the radius, the ray count, the seed and the code that computes it
(service/render/raytrace.py's source plus REFERENCE_VERSION for this file's own logic). A cold cache is only slower.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from functools import cache
from pathlib import Path

import numpy as np

from service.render.raytrace import Tracer, reference_ao
from service.scene.camera import Camera, pixel_rays_world
from service.scene.geometry import Geometry

REFERENCE_VERSION = 1
CACHE_DIR = Path(__file__).resolve().parents[1] / ".cache" / "reference"


@cache
def _code_hash() -> str:
    import service.render.raytrace as rt
    from service.render import ray_kernels, ray_pattern

    modules = (rt, ray_kernels, ray_pattern)
    return hashlib.sha256(b"".join(Path(m.__file__).read_bytes() for m in modules)).hexdigest()


def reference_key(geometry: Geometry, camera: Camera, radius: float, rays: int, seed: int = 0) -> str:
    h = hashlib.sha256()
    h.update(f"v{REFERENCE_VERSION}:{_code_hash()}:".encode())
    for a in (geometry.vertices, geometry.faces):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(np.ascontiguousarray(camera.view, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(camera.proj, dtype=np.float64).tobytes())
    h.update(f"{camera.width}x{camera.height}:{radius!r}:{rays}:{seed}".encode())
    return h.hexdigest()


_tracers: dict[str, Tracer] = {}


def _tracer(geometry: Geometry) -> Tracer:
    t = _tracers.get(geometry.mesh_id)
    if t is None:
        if len(_tracers) >= 4:
            _tracers.pop(next(iter(_tracers)))
        t = _tracers[geometry.mesh_id] = Tracer(geometry.vertices, geometry.faces)
    return t


def reference(
    geometry: Geometry, camera: Camera, radius: float, rays: int, seed: int = 0, use_cache: bool = True
) -> dict[str, np.ndarray]:
    """{'ao': (H,W) float32, 'hit': (H,W) bool, 'depth': (H,W) float32 view depth (inf on a miss)}."""
    path = CACHE_DIR / f"{reference_key(geometry, camera, radius, rays, seed)}.npz"
    if use_cache and path.is_file():
        try:
            with np.load(path) as z:
                return {k: z[k] for k in ("ao", "hit", "depth")}
        except (OSError, ValueError, KeyError):
            pass  # a torn or stale file: recompute
    origins, dirs = pixel_rays_world(camera)
    ref = reference_ao(_tracer(geometry), origins, dirs, radius, rays, seed)
    h, w = camera.height, camera.width
    forward = -camera.camera_to_world[:3, 2]
    depth = np.where(ref["hit"], ref["t"] * (dirs @ forward), np.inf).astype(np.float32)
    out = {"ao": ref["ao"].reshape(h, w), "hit": ref["hit"].reshape(h, w), "depth": depth.reshape(h, w)}
    if use_cache:
        CACHE_DIR.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=CACHE_DIR, suffix=".tmp")
        os.close(fd)
        try:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **out)
            os.replace(tmp, path)  # atomic: concurrent runs never read half a file
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return out
