"""Half-resolution AO (request option ao_resolution "half"): the upsample shader against its NumPy twin, the
accuracy it costs against the ray-traced truth, odd sizes, and the request plumbing."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from service.render import denoise, packing, upsample
from service.render.job import MeshData, RenderJob
from service.render.raytrace import Tracer, reference_ao
from service.scene.camera import pixel_rays_world
from service.scene.samples import box, combine, sphere
from tests.conftest import ao_float, make_camera


def _scene():
    return combine(
        [box((6, 0.1, 6), (0, -0.05, 0)), box((6, 3, 0.1), (0, 1.5, -1.55)), sphere(0.5, (0.3, 0.5, -0.4))],
        "upsample-scene",
    )


def _ortho_camera(g, eye, target, width: int, height: int, ortho_height: float = 3.0):
    from service.scene import camera as cam

    pose = cam.look_at(eye, target, (0.0, 1.0, 0.0))
    intr = cam.ortho_intrinsics(ortho_height, width, height)
    return cam.build_camera(pose, width, height, intr, g.vertices, g.faces, orthographic=True)


def _job(g, camera, method: str = "hemisphere", **changes) -> RenderJob:
    job = RenderJob(
        mesh_id=g.mesh_id,
        camera=camera,
        method=method,
        samples=16,
        radius=0.5,
        blur=True,
        outputs=("ao", "normal", "depth"),
        mesh=MeshData.of(g),
    )
    return dataclasses.replace(job, **changes)


def _capture_half(
    pipeline, job: RenderJob, got_raw: dict[str, np.ndarray] | None = None
) -> tuple[object, np.ndarray, np.ndarray]:
    """Render ``job`` at half-resolution AO; also return the G-buffer the half AO pass read and the half AO
    the upsample took (rows at the top first), captured at the pipeline's pass boundaries; ``got_raw`` gets
    the half AO pass's own AO as well (``raw``) where it writes guided texels."""
    got_raw = {} if got_raw is None else got_raw
    got: dict[str, np.ndarray] = {}
    ao_pass, blur_pass = pipeline._ao_pass, pipeline._blur_pass

    def capture_ao(job_, gtex, frame, extra):
        w, h = job_.camera.width, job_.camera.height
        got["gbuffer"] = np.frombuffer(gtex.read(alignment=1), dtype=np.uint8).reshape(h, w, 4)[::-1].copy()
        out = ao_pass(job_, gtex, frame, extra)
        if out[0].components == 4 and out[0].dtype == "nu2":  # the guided texel: AO in 16 bits
            texels = np.frombuffer(out[0].read(alignment=1), dtype=np.uint16).reshape(h, w, 4)
            got["raw"] = texels[::-1, :, 0] / 65535.0
        return out

    def capture_blur(job_, ao_tex, bent_tex, frame, **kw):
        out = blur_pass(job_, ao_tex, bent_tex, frame, **kw)
        w, h = job_.camera.width, job_.camera.height
        tex = out[0]
        if tex.components == 4:  # the guided texel (AO in 16 bits), which the upsample reads
            assert tex.dtype == "nu2"
            texels = np.frombuffer(tex.read(alignment=1), dtype=np.uint16).reshape(h, w, 4)
            got["ao"] = texels[::-1, :, 0] / 65535.0
        else:
            got["ao"] = np.frombuffer(tex.read(alignment=1), dtype=np.uint8).reshape(h, w)[::-1] / 255.0
        return out

    pipeline._ao_pass, pipeline._blur_pass = capture_ao, capture_blur
    try:
        res = pipeline.render(job)
    finally:
        pipeline._ao_pass, pipeline._blur_pass = ao_pass, blur_pass
    got_raw.update(got)
    return res, got["gbuffer"], got["ao"]


@pytest.mark.parametrize(
    ("width", "height", "encoding", "ortho"),
    [(96, 64, "camera", False), (45, 31, "camera", False), (64, 48, "view", False), (64, 48, "camera", True)],
)
def test_shader_matches_the_numpy_twin(pipeline, width: int, height: int, encoding: str, ortho: bool) -> None:
    g = _scene()
    if ortho:
        camera = _ortho_camera(g, (1.2, 1.4, 2.6), (0, 0.4, -0.6), width, height)
    else:
        camera = make_camera(g, eye=(1.2, 1.4, 2.6), target=(0, 0.4, -0.6), width=width, height=height)
    full, gbuffer_half, ao_half = _capture_half(pipeline, _job(g, camera, normal_encoding=encoding, ao_scale=0.5))
    assert "upsample" in full.timings_ms and "downsample" in full.timings_ms and "gbuffer_half" not in full.timings_ms
    assert full.ao is not None
    # the half AO pass read every other texel of the full G-buffer, exactly (the mesh is rasterised once)
    assert gbuffer_half.shape[:2] == upsample.half_size(width, height)[::-1]
    assert np.array_equal(gbuffer_half, upsample.downsampled(full.gbuffer))
    twin = upsample.upsample(ao_half, full.gbuffer, camera, encoding)
    diff = np.abs(np.floor(twin * 255 + 0.5) - full.ao.astype(float))
    assert np.mean(diff <= 1) > 0.999 and diff.max() <= 3
    # the outputs still come from the full-resolution G-buffer
    ref = pipeline.render(_job(g, camera, normal_encoding=encoding))
    assert np.array_equal(full.gbuffer, ref.gbuffer)
    assert np.all(full.ao[~packing.unpack_mask(full.gbuffer)] == 255)


def test_rtao_at_half_resolution_runs_the_half_schedule_of_its_twin(pipeline) -> None:
    """At half resolution rtao's a-trous runs its half schedule (two iterations, a wider extent: denoise.ATROUS
    .half_steps): the GL passes on the half AO give what the twin's half schedule gives (measured: within half
    an 8-bit code, the twin's last pass rounding to 8 bits), and the full frame's schedule another image
    (measured: 0.004 apart on average)."""
    g = _scene()
    camera = make_camera(g, eye=(1.2, 1.4, 2.6), target=(0, 0.4, -0.6), width=192, height=144)
    job = dataclasses.replace(_job(g, camera, "rtao", samples=4), ao_scale=0.5)
    got: dict[str, np.ndarray] = {}
    _, gbuffer_half, ao_half = _capture_half(pipeline, job, got)
    half = upsample.half_camera(camera)
    f = denoise.ATROUS.for_resolution(0.5)
    assert f.steps == denoise.ATROUS.half_steps != denoise.ATROUS.steps and f.extent > denoise.ATROUS.extent
    assert denoise.ATROUS.for_resolution(1.0) is denoise.ATROUS and denoise.BLUR.for_resolution(0.5) is denoise.BLUR

    def twin(filt: denoise.Filter) -> np.ndarray:
        return denoise.denoise(got["raw"], gbuffer_half, half.far, half.scale, half.offset, filt, job.radius, 4)

    mask = packing.unpack_mask(gbuffer_half)
    d = np.abs(twin(f) - ao_half)[mask] * 255
    assert d.max() <= 1.0 + 1e-6, d.max()
    assert np.abs(twin(denoise.ATROUS) - twin(f))[mask].mean() > 0.002


@pytest.mark.parametrize(("method", "blur"), [("hemisphere", True), ("rtao", True), ("hemisphere", False)])
def test_float_ao_at_half_resolution_is_the_8bit_image_unrounded(pipeline, method: str, blur: bool) -> None:
    """Half-resolution AO into a float output (ao.npy, ao.exr, a 16-bit PNG): the same passes on float
    targets and the upsample storing R32F. Its AO is what the 8-bit image rounds (within 0.55 of a code, the
    8-bit path holding its guided texel in 16 bits; measured 0.50; unblurred 0.96), in finer steps than 8 bits, open
    where nothing was drawn."""
    g = _scene()
    camera = make_camera(g, eye=(1.2, 1.4, 2.6), target=(0, 0.4, -0.6), width=96, height=64)
    eight = pipeline.render(_job(g, camera, method, ao_scale=0.5, blur=blur))
    fine = pipeline.render(_job(g, camera, method, ao_scale=0.5, blur=blur, formats={"ao": "npy"}))
    assert fine.ao.dtype == np.float32 and eight.ao.dtype == np.uint8 and "upsample" in fine.timings_ms
    mask = packing.unpack_mask(fine.gbuffer)
    codes = fine.ao[mask] * 255
    # unblurred, the 8-bit AO is rounded before the upsample too: within a code
    assert np.abs(codes - eight.ao[mask]).max() <= (0.55 if blur else 1.0)
    shaded = codes[codes < 254]
    assert len(shaded) > 1000 and np.mean(np.abs(shaded - np.round(shaded)) > 0.01) > 0.5  # finer than codes
    assert np.all(fine.ao[~mask] == 1.0)


@pytest.mark.parametrize("method", ["hemisphere", "rtao"])
def test_bent_normals_at_half_resolution_come_up_as_the_twin_brings_them(pipeline, method: str) -> None:
    """With bent normals asked for, the upsample brings the half-resolution bent normals (as the denoiser left
    them, RGBA16F) up with the AO's weights: upsample.upsample_bent's, to fp16 rounding; unit once
    normalised, 0 where nothing was drawn."""
    g = _scene()
    camera = make_camera(g, eye=(1.2, 1.4, 2.6), target=(0, 0.4, -0.6), width=96, height=64)
    job = _job(g, camera, method, ao_scale=0.5, outputs=("ao", "normal", "bent_normal"))
    got: dict[str, np.ndarray] = {}
    blur_pass = pipeline._blur_pass

    def capture(job_, ao_tex, bent_tex, frame, **kw):
        out = blur_pass(job_, ao_tex, bent_tex, frame, **kw)
        w, h = job_.camera.width, job_.camera.height
        got["bent"] = np.frombuffer(out[1].read(alignment=1), dtype=np.float16).reshape(h, w, 4)[::-1, :, :3]
        return out

    pipeline._blur_pass = capture
    try:
        res = pipeline.render(job)
    finally:
        pipeline._blur_pass = blur_pass
    assert got["bent"].shape[:2] == upsample.half_size(96, 64)[::-1] and "upsample" in res.timings_ms
    twin = upsample.upsample_bent(got["bent"].astype(np.float64), res.gbuffer, camera)
    mask = packing.unpack_mask(res.gbuffer)
    scale = np.abs(twin[mask]).max()
    assert scale > 0.1 and np.abs(res.bent[mask] - twin[mask]).max() < 2e-3 * scale
    assert np.all(res.bent[~mask] == 0)
    unit = res.bent[mask] / np.linalg.norm(res.bent[mask], axis=-1, keepdims=True)
    assert np.isfinite(unit).all()


def test_half_camera_puts_half_texels_on_full_texel_rays() -> None:
    """Texel q of the half camera looks along the ray of the full camera's texel 2q, odd sizes included."""
    from service.scene.camera import pixel_rays_camera

    g = _scene()
    for width, height in ((96, 64), (45, 31), (7, 3)):
        camera = make_camera(g, eye=(1.2, 1.4, 2.6), target=(0, 0.4, -0.6), width=width, height=height)
        half = upsample.half_camera(camera)
        assert (half.width, half.height) == upsample.half_size(width, height)
        assert np.allclose(pixel_rays_camera(half), upsample.downsampled(pixel_rays_camera(camera)), atol=1e-12)


def test_half_resolution_costs_little_accuracy(pipeline) -> None:
    """Against the truth at 384x288: the screen-space methods lose a few tenths of a dB at most (measured
    here -0.36 hemisphere, -0.05 gtao; on the 512² bench views -0.4 to +0.1 dB). The loss grows as the image
    shrinks (here -0.8/-0.3 dB at 256x192, -1.6/-1.1 at 128x96): half resolution is for large images."""
    g = _scene()
    camera = make_camera(g, eye=(1.2, 1.4, 2.6), target=(0, 0.4, -0.6), width=384, height=288)
    origins, dirs = pixel_rays_world(camera)
    truth = reference_ao(Tracer(g.vertices, g.faces), origins, dirs, 0.5, 128)["ao"].reshape(288, 384)
    for method in ("hemisphere", "gtao"):
        full = pipeline.render(_job(g, camera, method))
        half = pipeline.render(_job(g, camera, method, ao_scale=0.5))
        mask = packing.unpack_mask(full.gbuffer)

        def psnr(ao: np.ndarray, mask: np.ndarray = mask) -> float:
            return float(-10 * np.log10(np.mean((ao[mask] - truth[mask]) ** 2)))

        assert psnr(ao_float(half)) > psnr(ao_float(full)) - 0.5, method
        assert np.abs(ao_float(half) - ao_float(full))[mask].mean() < 0.02


# The upsample alone: the reference itself at the half texels (each at its full texel 2q), brought up with
# the full G-buffer, against the reference (RMSE on the evaluation mask, 256²). Measured with PLANE_SIGMA 0.02
# (before): 0.01023 and 0.00909; with 0.002: 0.00855 and 0.00831 (a sample off the pixel's tangent plane is
# across a crease or on another surface, where AO changes fast).
UPSAMPLE_ALONE = {"stairs/side": 0.00855, "boxes/above": 0.00831}


@pytest.mark.parametrize("view", list(UPSAMPLE_ALONE))
def test_the_upsample_alone_keeps_to_the_pixels_surface(pipeline, view: str) -> None:
    from bench import reference_cache
    from bench.harness import eval_mask, job_for
    from bench.scenes import bench_views

    (bv,) = bench_views(names=[view])
    job = job_for(bv, 256, "hemisphere")
    ref = reference_cache.reference(bv.scene.geometry, job.camera, bv.scene.radius, 256)
    res = pipeline.render(job)
    mask = eval_mask(res.gbuffer, ref, job.camera)
    up = upsample.upsample(upsample.downsampled(ref["ao"][..., None])[..., 0], res.gbuffer, job.camera)
    rmse = float(np.sqrt(np.mean((up[mask] - ref["ao"][mask]) ** 2)))
    assert rmse <= UPSAMPLE_ALONE[view] * 1.04, (view, rmse)


def test_orthographic_half_resolution_does_not_depend_on_the_eyes_distance(pipeline) -> None:
    """An orthographic view at half resolution: rtao within 4 dB of its full-resolution frame against the truth
    and above 39.5 dB (measured 3.2-3.4 dB apart, half 40.4-40.6 dB; with the hash's white noise for the rays,
    before ray_pattern.screen_randoms, 2.2-2.5 apart and 40.3-40.5: the full frame gained more, +1.0 dB;
    perspective views lose 1-3 dB at 512²), and the same with the eye 100x as far along its
    ray (measured 0.01 dB apart): the upsample weighs plane distances over a depth set by the frame's height
    (upsample.ORTHO_DEPTH), not by the eye's distance, which an orthographic view leaves free (over -z: 1.1
    dB apart here, 3.8-8.5 dB lost on two of the built-in samples' views at 512²)."""
    g = _scene()
    target = np.array([0.0, 0.4, -0.6])
    scores = []
    for far in (3.0, 300.0):  # (nearer, the camera's plane cuts the floor)
        eye = target + far * (np.array([1.2, 1.4, 2.6]) - target)
        camera = _ortho_camera(g, eye, target, 192, 144)
        origins, dirs = pixel_rays_world(camera)
        truth = reference_ao(Tracer(g.vertices, g.faces), origins, dirs, 0.5, 128)["ao"].reshape(144, 192)
        full = pipeline.render(_job(g, camera, "rtao"))
        half = pipeline.render(_job(g, camera, "rtao", ao_scale=0.5))
        mask = packing.unpack_mask(full.gbuffer)

        def psnr(ao: np.ndarray, mask: np.ndarray = mask, truth: np.ndarray = truth) -> float:
            return float(-10 * np.log10(np.mean((ao[mask] - truth[mask]) ** 2)))

        scores.append((psnr(ao_float(full)), psnr(ao_float(half))))
    (full_near, half_near), (full_far, half_far) = scores
    assert half_near > full_near - 4.0 and half_far > full_far - 4.0 and min(half_near, half_far) > 39.5, scores
    assert abs(half_far - half_near) < 0.5, scores


def test_request_option_and_meta(client) -> None:
    base = {"sample": "cornell-box", "width": 64, "height": 48}
    for method, expect in (("hemisphere", "half"), ("rtao", "half"), ("reference", "full")):
        params = {**base, "method": method, "ao_resolution": "half"}
        if method == "reference":
            params["samples"] = 16
        r = client.post("/v1/render", data={"params": json.dumps(params)})
        assert r.status_code == 200, r.text
        meta = r.json()["meta"]
        assert meta["ao_resolution"] == expect
        assert ("upsample" in meta["timings_ms"]) == (expect == "half")
    r = client.post("/v1/render", data={"params": json.dumps({**base, "ao_resolution": "quarter"})})
    assert r.status_code == 422 and "ao_resolution" in r.text
