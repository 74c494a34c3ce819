"""Rendering and scoring a case's shots: the Runner (jobs, frames, cached references) and the scores."""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench import reference_cache
from bench.harness import REFERENCE_RAYS
from bench.stability import scenes as S
from service.render import auto, packing
from service.render.job import MeshData, RenderJob, RenderResult, crop_result
from service.render.methods import METHODS
from service.render.raytrace import Tracer, camera_facing
from service.scene import camera as cm
from service.scene import views

ROOT = Path(__file__).resolve().parents[2]  # the checkout (this file is bench/stability/runner.py)
SIZE = 256
# "default": what a request that names no method gets for the shot (service/render/auto.py: default_choice,
# as service/request/plan.py asks it: half resolution allowed, the view's radius reach), rtao/high at half
# resolution on llvmpipe: the one path here whose AO is not computed at every pixel.
DEFAULT = "default"
METHOD_ORDER = ("hemisphere", "hbao", "gtao", "ssrt", "rtao", DEFAULT)
GL_METHODS = ("hemisphere", "hbao", "gtao", "ssrt")
FLOAT_METHODS = ("hemisphere", "hbao", "gtao")  # what the float G-buffer variant runs (one layer, no extra targets)
ORBIT_FRAMES = 16
GUARD_BANDS = (0.0, 0.1, 0.25)
THICKNESSES = (0.0, 0.5, 1.0, 2.0, 4.0)
EDGE_STRIP = 1 / 16  # the border strip of the screen-edge case, as a fraction of the image side
NEAR_FOR_DEPTH = 0.05  # explicit near of the depth-precision case (the fitted one clips its nearest cluster)
GRAZING_HALO_PX = 24  # the grazing case's plane pixels this near the box on screen are its halo, at SIZE
HALO_PX = 8  # the band around a near object's silhouette where halos show, in pixels at SIZE


# -- measuring ----------------------------------------------------------------------------------------


def score(ao: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """RMSE, bias (mean signed error, > 0 = too open), MAE and the pixel count over ``mask``."""
    e = ao[mask].astype(np.float64) - ref[mask].astype(np.float64)
    if not e.size:
        return {"rmse": float("nan"), "bias": float("nan"), "mae": float("nan"), "pixels": 0}
    return {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "bias": float(np.mean(e)),
        "mae": float(np.mean(np.abs(e))),
        "pixels": int(e.size),
    }


def flicker(frames: list[np.ndarray], ref_frames: list[np.ndarray], masks: list[np.ndarray]) -> dict[str, float]:
    """Frame-to-frame change of a method against the reference's: mean |dAO| over the pixels scored in both
    frames of each consecutive pair, pooled over the pairs; ratio = method / reference."""
    dm, dr = [], []
    for i in range(1, len(frames)):
        m = masks[i] & masks[i - 1]
        dm.append(np.abs(frames[i][m] - frames[i - 1][m]))
        dr.append(np.abs(ref_frames[i][m] - ref_frames[i - 1][m]))
    mean_m = float(np.mean(np.concatenate(dm)))
    mean_r = float(np.mean(np.concatenate(dr)))
    return {"delta": mean_m, "ref_delta": mean_r, "ratio": mean_m / max(mean_r, 1e-12)}


def decoded_outputs_finite(result: RenderResult) -> bool:
    """No NaN or infinity in anything decoded from a result (AO, normals, depth); and AO in [0, 1]."""
    n = packing.unpack_normal_encoded(result.gbuffer, "camera" if result.to_eye is None else "view", result.to_eye)
    ok = bool(np.all(np.isfinite(n)) and np.all(np.isfinite(packing.unpack_depth(result.gbuffer, 1.0))))
    if result.ao is not None:
        ao = result.ao.astype(np.float64) / 255
        ok = ok and bool(np.all(np.isfinite(ao)))
    return ok


@dataclass
class Frame:
    """One render with what scoring it needs."""

    result: RenderResult
    ao: np.ndarray  # (H,W) float in [0, 1]
    camera: cm.Camera  # the camera of the (uncropped) frame the outputs are cut from
    ms: float = 0.0  # the frame's own time (sum of its passes)


@dataclass
class Runner:
    """Renders the stability cases on a Pipeline (the service's, in this process) and scores them against
    references from bench/reference_cache.py."""

    pipeline: Any
    size: int = SIZE
    rays: int = REFERENCE_RAYS
    use_cache: bool = True
    float_pipeline: Any = None
    _tracers: dict[str, Tracer] = field(default_factory=dict)

    # cameras and jobs
    def camera(
        self,
        case: S.Case,
        shot: S.Shot,
        guard_band: float = 0.0,
        near: float | None = None,
        far: float | None = None,
    ) -> cm.Camera:
        w, h = shot.width or self.size, shot.height or self.size
        near = shot.near if near is None else near
        far = shot.far if far is None else far
        return views.build(shot.camera, case.geometry, w, h, near, far, guard_band)

    def job(
        self,
        case: S.Case,
        camera: cm.Camera,
        method: str,
        *,
        radius: float | None = None,
        samples: int | None = None,
        blur: bool = True,
        params: dict[str, float] | None = None,
        normal_encoding: str = "camera",
        crop: tuple[int, int] = (0, 0),
        outputs: tuple[str, ...] = ("ao",),
    ) -> RenderJob:
        g = case.geometry
        radius = case.radius if radius is None else radius
        ao_scale = 1.0
        if method == DEFAULT:
            reach = views.radius_reach(camera, g, radius)
            c = auto.default_choice(self.pipeline.renderer, blur, ("full", "half"), reach)
            method, samples, ao_scale = c.method, samples or c.samples, c.ao_scale
        meth = METHODS[method]
        return RenderJob(
            mesh_id=g.mesh_id,
            camera=camera,
            method=method,
            samples=samples or meth.default_samples,
            radius=radius,
            blur=blur and meth.blurred,
            outputs=outputs,
            params=dict(params or {}),
            mesh=MeshData.of(g),
            crop=crop,
            normal_encoding=normal_encoding,
            ao_scale=ao_scale,
        )

    def render(self, job: RenderJob, float_gbuffer: bool = False) -> Frame:
        pipe = self.float_pipeline if float_gbuffer else self.pipeline
        raw = pipe.render(job)
        res = crop_result(raw, job.crop)
        ao = np.ones(res.gbuffer.shape[:2]) if res.ao is None else res.ao.astype(np.float64) / 255
        return Frame(res, ao, job.camera, float(sum(raw.timings_ms.values())))

    def shoot(self, case: S.Case, shot: S.Shot, method: str, guard_band: float = 0.0, **kw: Any) -> Frame:
        cam = self.camera(case, shot, guard_band)
        crop = views.guard_pixels(shot.width or self.size, shot.height or self.size, guard_band)
        return self.render(self.job(case, cam, method, crop=crop, **kw))

    def time(self, job: RenderJob, repeats: int = 5, float_gbuffer: bool = False) -> dict[str, float]:
        """Median over ``repeats`` renders (after one warm-up) of each pass and of the frame."""
        pipe = self.float_pipeline if float_gbuffer else self.pipeline
        pipe.render(job)
        runs = [pipe.render(job).timings_ms for _ in range(repeats)]
        out = {k: statistics.median(r.get(k, 0.0) for r in runs) for k in {k for r in runs for k in r}}
        out["frame"] = statistics.median(sum(r.values()) for r in runs)
        return out

    # the truth
    def reference(self, case: S.Case, camera: cm.Camera, radius: float | None = None, seed: int = 0) -> dict:
        r = case.radius if radius is None else radius
        return reference_cache.reference(case.geometry, camera, r, self.rays, seed, use_cache=self.use_cache)

    def tracer(self, case: S.Case) -> Tracer:
        g = case.geometry
        if g.mesh_id not in self._tracers:
            self._tracers[g.mesh_id] = Tracer(g.vertices, g.faces)
        return self._tracers[g.mesh_id]

    def hits(self, case: S.Case, camera: cm.Camera) -> tuple[np.ndarray, np.ndarray]:
        """(H,W) triangle hit by each pixel centre's ray (-1: none) and (H,W,3) world hit positions."""
        o, d = cm.pixel_rays_world(camera)
        t, tri, _ = self.tracer(case).first_hit(o, d)
        pos = o + d * np.where(np.isfinite(t), t, 0.0)[:, None]
        h, w = camera.height, camera.width
        return tri.reshape(h, w), pos.reshape(h, w, 3)

    def part_mask(self, case: S.Case, camera: cm.Camera, *names: str) -> np.ndarray:
        tri, _ = self.hits(case, camera)
        out = np.zeros(tri.shape, dtype=bool)
        for name in names:
            lo, hi = case.parts[name]
            out |= (tri >= lo) & (tri < hi)
        return out

    def true_normals(self, case: S.Case, camera: cm.Camera) -> np.ndarray:
        """(H,W,3) camera-space shading normals at each pixel centre's hit, as the G-buffer pass computes
        them (vertex normals interpolated at the hit, turned to face the eye); NaN where the ray misses."""
        g = case.geometry
        o, d = cm.pixel_rays_world(camera)
        t, tri, _ = self.tracer(case).first_hit(o, d)
        hit = tri >= 0
        out = np.full((len(t), 3), np.nan)
        if hit.any():
            p = o[hit] + d[hit] * t[hit, None]
            n = self.tracer(case).interpolate(g.normals, p, tri[hit])
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            out[hit] = camera_facing(n, d[hit]) @ camera.view[:3, :3].T
        return out.reshape(camera.height, camera.width, 3)
