"""The kernel frame of the methods that rotate a kernel about the normal (hemisphere, ssrt;
shaders/packing.glsl's noise_frame, NumPy twin packing.noise_frame): the 4x4 noise's 16 rotations stay 16 on
every surface. Projecting the camera-space vector (r, 0) onto the tangent plane, as before, left two on every
surface whose normal is perpendicular to the view axis (floors, walls, ceilings seen at a slant): the
kernel kept one orientation along them and its errors lined up into the streaks and bands of the
cornell-box sample (docs/samples.md)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bench import reference_cache
from bench.harness import REFERENCE_RAYS, ao_of, eval_mask, metrics
from bench.samples import sample_job
from service.render import packing
from service.render.hemisphere import hemisphere_ao
from service.render.methods import HEMISPHERE, noise_texture
from service.scene.samples import get_sample

NOISE = noise_texture().reshape(-1, 2).astype(np.float64) / 255 * 2 - 1


def _angles(frames: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Tangent angles in degrees in a fixed frame about n."""
    f = packing.view_frame(n)
    t = frames[..., 0]
    return np.degrees(np.arctan2(t @ f[:, 1], t @ f[:, 0])) % 360


@pytest.mark.parametrize(
    "n", [(0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.6, 0.0, 0.8), (0.0, 0.0, 1.0), (0.3, -0.4, 0.866)]
)
def test_the_16_noise_rotations_stay_16_on_every_surface(n) -> None:
    n = np.asarray(n) / np.linalg.norm(n)
    frames = packing.noise_frame(np.broadcast_to(n, (16, 3)), NOISE)
    t, b, nn = frames[..., 0], frames[..., 1], frames[..., 2]
    assert np.allclose(np.linalg.norm(t, axis=1), 1) and np.allclose(t @ n, 0, atol=1e-12)
    assert np.allclose(np.cross(t, b), nn) and np.allclose(nn, n)
    gaps = np.diff(np.sort(_angles(frames, n)))
    assert gaps.min() > 10.0, gaps  # 16 rotations ~22.5 degrees apart (the texture's own spacing)
    # what the projection of (r, 0) gave: where n is perpendicular to the view axis, two directions only
    rnd = np.concatenate([NOISE, np.zeros((16, 1))], axis=1)
    old = rnd - np.outer(rnd @ n, n)
    old /= np.linalg.norm(old, axis=1, keepdims=True)
    distinct = len(np.unique(np.round(old, 6), axis=0))
    assert distinct == 2 if abs(n[2]) < 1e-9 else distinct == 16


def test_gl_hemisphere_pass_matches_its_twin_on_slanted_walls(pipeline) -> None:
    """The hemisphere's AO pass (no denoiser) on the cornell-box sample (floor, ceiling and side walls all
    perpendicular to the view axis) against service/render/hemisphere.py: the kernel frames agree. With the
    old frame it is 0.015 apart on average (measured), five times the bound."""
    s = get_sample("cornell-box")
    job = dataclasses.replace(sample_job("cornell-box", 96, "hemisphere"), blur=False)
    res = pipeline.render(job)
    cam = job.camera
    twin = hemisphere_ao(res.gbuffer, cam.far, cam.scale, cam.offset, s.radius, job.samples, HEMISPHERE.params)
    d = np.abs(twin - ao_of(res))[packing.unpack_mask(res.gbuffer)]
    # measured: mean 0.0005, every pixel within one code (the 8-bit output rounding)
    assert d.mean() < 0.003 and (d <= 1 / 255).mean() > 0.98, (d.mean(), (d <= 1 / 255).mean())


def test_ssrt_on_the_cornell_box_sample_has_no_bands(pipeline) -> None:
    """ssrt (its medium preset) on the cornell-box sample at 256², denoised, against the truth: with the
    degenerate frame its few rays kept one orientation along the walls and drew bands along the room's edges
    (24.9 dB, bias +0.020, at 3 rays of 8 steps); measured now, at 4 rays, 36.0 dB, bias +0.0003."""
    s = get_sample("cornell-box")
    job = sample_job("cornell-box", 256, "ssrt")
    ref = reference_cache.reference(s.geometry, job.camera, s.radius, REFERENCE_RAYS)
    res = pipeline.render(job)
    m = metrics(ao_of(res), ref["ao"], eval_mask(res.gbuffer, ref, job.camera))
    assert m["psnr"] > 34.0 and abs(m["bias"]) < 0.005, m
