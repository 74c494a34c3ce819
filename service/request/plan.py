"""Validated params + resolved geometry -> one RenderJob per view (shared by the API and the CLI)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from service.render import auto, images
from service.render.job import RenderJob
from service.render.methods import METHODS, Method
from service.request.errors import RequestError
from service.request.params import CameraSpec as CameraParams
from service.request.params import LookAtCamera, RenderParams
from service.request.resolve import Resolved
from service.scene import views
from service.scene.camera import Camera, CameraError
from service.scene.ground import GroundError, GroundSpec, with_ground
from service.settings import Settings


@dataclasses.dataclass(frozen=True)
class View:
    """One view of a request: where it is in the request, its camera spec, its image size, and notes on
    it for the metadata (what a camera form could not carry over, which transforms frame it is)."""

    where: list[str | int]
    spec: views.CameraSpec
    size: tuple[int, int]
    notes: tuple[str, ...] = ()
    frame: dict[str, Any] | None = None
    up_from_params: bool = False  # its look-at took params.up (so a bad up is that field's)


def _spec(where: list[str | int], make: Callable[[], views.CameraSpec]) -> views.CameraSpec:
    try:
        return make()
    except CameraError as exc:  # the OpenCV form checks K and its pose while converting
        raise RequestError(422, ["params", *where, exc.field], str(exc)) from None


def _camera_view(where: list[str | int], c: CameraParams, p: RenderParams) -> View:
    """The view of a camera of the request: a look-at that names no up takes the request's."""
    inherit = isinstance(c, LookAtCamera) and "up" not in c.model_fields_set
    if inherit:
        c = c.model_copy(update={"up": p.up})
    return View(where, _spec(where, c.spec), (p.width, p.height), up_from_params=inherit)


def camera_views(p: RenderParams, r: Resolved) -> list[View]:
    """Every view of the request, in order."""
    size = (p.width, p.height)
    if p.cameras:
        return [_camera_view(["cameras", i], c, p) for i, c in enumerate(p.cameras)]
    if p.orbit:
        o = p.orbit
        try:
            poses = views.orbit_poses(r.base_geometry, o.n, o.elevation_deg, o.fov_y_deg, o.distance, p.up)
        except CameraError as exc:
            raise RequestError(422, ["params", "orbit", exc.field], str(exc)) from None
        return [View(["orbit"], views.CameraSpec.pose(poses[i], o.fov_y_deg), size) for i in o.views]
    if p.transforms is not None:
        t = p.transforms
        # The file's own size per frame, unless the request names one (then the lens is scaled to it).
        explicit = bool({"width", "height"} & p.model_fields_set)
        out = []
        for i, frame in enumerate(t.frames):
            spec, notes = t.view(i, p.width, p.height)
            extra = frame.model_extra or {}
            info: dict[str, Any] = {"index": i}
            if isinstance(extra.get("file_path"), str):
                info["file_path"] = extra["file_path"]
            frame_size = size if explicit else t.size(i, p.width, p.height)
            out.append(View(["transforms", "frames", i], spec, frame_size, tuple(notes), info))
        return out
    if p.camera is not None:
        return [_camera_view(["camera"], p.camera, p)]
    if r.sample is not None:
        s = r.sample
        return [View(["camera"], views.CameraSpec.look_at(s.eye, s.target, fov_y_deg=s.fov_y_deg), size)]
    spec = views.framing(r.base_geometry, *size, up=p.up)
    eye, target = (np.round(np.asarray(v), 4).tolist() for v in (spec.eye, spec.target))
    up = "" if "up" in p.model_fields_set else " (Y up; give up, e.g. [0, 0, 1], for a file that is not)"
    note = (
        f"no camera given: the mesh framed from eye {eye} towards its centre {target}, fov_y_deg "
        f"{spec.fov_y_deg:g}{up}; name a camera for another view"
    )
    return [View(["camera"], spec, size, (note,))]


def radius_for(p: RenderParams, r: Resolved) -> float:
    """The AO radius: the request's, the sample's, or the default of the mesh (without its ground)."""
    return p.radius or (r.sample.radius if r.sample else views.default_radius(r.base_geometry))


def ground_spec(p: RenderParams) -> GroundSpec | None:
    if p.ground is False:
        return None
    return GroundSpec(normal=p.up) if p.ground is True else p.ground.spec(p.up)


def add_ground(p: RenderParams, r: Resolved) -> Resolved:
    """The resolved scene with the request's ground added (unchanged when it asks for none)."""
    spec = ground_spec(p)
    if spec is None:
        return r
    try:
        g, hidden = with_ground(r.geometry, spec, radius_for(p, r))
    except GroundError as exc:
        raise RequestError(422, ["params", "ground", exc.field], str(exc)) from None
    lo, hi = g.vertices[-4:].min(axis=0), g.vertices[-4:].max(axis=0)
    meta = {"visible": spec.visible, "bounds": [lo.tolist(), hi.tolist()]}
    return dataclasses.replace(r, geometry=g, base=r.geometry, hidden_faces=hidden, ground=meta)


def choose_method(
    p: RenderParams, renderer: str | None, width: int, height: int, reach: Callable[[], float] = lambda: 0.0
) -> tuple[Method, int, str | None, float]:
    """(method, samples, note, AO scale) for one view of ``width`` x ``height``: the named method, or the
    chart's choice (method "auto", or none named), which may be at half resolution for a large enough view.
    ``reach``: the view's views.radius_reach, asked for only where it matters (past auto.SCREEN_REACH the
    chart chooses among the ray-traced methods, and a named screen-space method gets a note)."""
    ao_scale = 0.5 if p.ao_resolution == "half" else 1.0
    if p.method is not None and p.method != "auto":
        meth = METHODS[p.method]
        note = None
        if meth.shader is not None and (r := reach()) > auto.SCREEN_REACH:
            note = auto.reach_note(r)
        return meth, p.samples or (meth.presets[p.quality] if p.quality else meth.default_samples), note, ao_scale
    if p.method == "auto":  # a target PSNR as the chart measured it: half resolution from the chart's size on
        resolutions = p.ao_resolutions(auto.chart_size(), width, height)
        choice = auto.choose(p.target_psnr, renderer, p.blur, resolutions, reach())
        samples = choice.samples
    else:
        # No method named: the chart's choice at about the old default's cost; a quality or a sample count
        # given with it applies to the chosen method. Half resolution at any size: below the chart's 256²
        # it loses more against the truth, but still far less than the full-resolution choice (54 bench
        # views, held-out: rtao high@half 34.5 / 31.2 dB at 128² / 64² against hemisphere/high's 24.3 /
        # 24.3, at 0.92x / 1.29x its frame).
        choice = auto.default_choice(renderer, p.blur, p.ao_resolutions(0, width, height), reach())
        meth = METHODS[choice.method]
        samples = p.samples or (meth.presets[p.quality] if p.quality else choice.samples)
    # an ao_resolution the request names is kept
    return METHODS[choice.method], samples, choice.note, ao_scale if p.ao_resolution else choice.ao_scale


def plan(p: RenderParams, r: Resolved, s: Settings, renderer: str | None = None) -> list[RenderJob]:
    """``renderer``: the GL renderer of the workers, for method "auto" (its hardware class)."""
    radius = radius_for(p, r)
    formats = images.formats_for(p.outputs, p.formats.named())
    jobs = []
    for v in camera_views(p, r):
        width, height = v.size
        try:
            camera: Camera = views.build(v.spec, r.geometry, width, height, p.near, p.far, p.guard_band)
        except CameraError as exc:
            # near/far are the request's own fields; anything else is a field of this view's camera.
            field = exc.field
            if v.frame is not None and field in ("camera_to_world", "intrinsics"):
                field = "transform_matrix" if field == "camera_to_world" else "fl_x"
            if field == "up" and v.up_from_params:
                loc: list[str | int] = ["params", "up"]
            elif field in ("near", "far"):
                loc = ["params", field]
            else:
                loc = ["params", *v.where, field]
            raise RequestError(422, loc, str(exc)) from None
        meth, samples, note, ao_scale = choose_method(
            p, renderer, width, height, lambda c=camera: views.radius_reach(c, r.geometry, radius)
        )
        view_note = "; ".join(x for x in (note, *v.notes) if x) or None
        jobs.append(
            RenderJob(
                mesh_id=r.geometry.mesh_id,
                camera=camera,
                method=meth.name,
                samples=samples,
                radius=radius,
                blur=p.blur and meth.blurred,
                outputs=tuple(p.outputs),
                png_compress_level=s.png_compress_level,
                crop=views.guard_pixels(width, height, p.guard_band),
                note=view_note,
                params={} if p.thickness is None else {"thickness": p.thickness},
                normal_encoding=p.normal_encoding,
                formats=formats,
                frame=v.frame,
                # rtao draws a level for its outputs and guide and finds its points by primary rays against
                # the full mesh (cpu_methods.traced_points); the reference rasterises the full mesh
                lod=p.lod == "auto" and (meth.shader is not None or meth.raster_surface),
                ao_scale=ao_scale if meth.blurred else 1.0,  # the reference traces every pixel
            )
        )
    return jobs


def camera_meta(c: Camera, crop: tuple[int, int]) -> dict[str, Any]:
    """The view as the service used it, in its own conventions (OpenGL axes, pixel centres at +0.5), so a
    client can check how its camera form was read."""
    gy, gx = crop
    h = c.height - 2 * gy
    fx, fy = c.scale[0] * c.width / 2, c.scale[1] * c.height / 2
    cx, cy = (c.offset[0] + 1) * c.width / 2 - gx, (1 - c.offset[1]) * c.height / 2 - gy
    out: dict[str, Any] = {
        "projection": "orthographic" if c.orthographic else "perspective",
        "camera_to_world": np.round(c.camera_to_world, 12).tolist(),
    }
    if c.orthographic:
        out["ortho_height"] = h / fy
    else:
        out["intrinsics"] = {"fx": fx, "fy": fy, "cx": cx, "cy": cy}
        out["fov_y_deg"] = float(np.degrees(2 * np.arctan(h / (2 * fy))))
    return out


def view_meta(job: RenderJob, payload: dict[str, Any], r: Resolved, renderer: str) -> dict[str, Any]:
    """The metadata of one rendered view, as the API and the CLI report it."""
    c = job.camera
    meta = {
        "width": c.width - 2 * job.crop[1],
        "height": c.height - 2 * job.crop[0],
        "guard_band_px": list(job.crop),
        "near": c.near,
        "far": c.far,
        "near_far_fitted": c.near_far_fitted,
        "visible": c.visible,
        "radius": job.radius,
        "method": job.method,
        "samples": job.samples,
        "blur": job.blur,
        "normal_encoding": job.normal_encoding,
        "params": {**METHODS[job.method].params, **job.params},
        "note": job.note,
        "triangles": r.base_geometry.triangles,
        "mesh_id": r.base_geometry.mesh_id,
        "sample": r.sample.name if r.sample else None,
        "coverage": payload.get("coverage"),
        "renderer": renderer,
        "worker": payload.get("worker"),
        "mesh_uploaded": payload.get("mesh_uploaded"),
        "formats": dict(job.formats),
        "camera": camera_meta(c, job.crop),
        "ground": r.ground,
        "lod": payload.get("lod"),
        "rays_traced": payload.get("rays_traced", 0),
        "ao_resolution": "half" if job.ao_scale < 1 else "full",
        "timings_ms": {"parse": r.parse_ms, "queue": payload.get("queue_ms", 0.0), **payload["timings_ms"]},
    }
    if job.frame is not None:
        meta["frame"] = job.frame
    return meta
