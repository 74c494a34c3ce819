"""Half-resolution AO: the half camera whose texel q is the full camera's texel 2q (shaders/downsample.frag
reads the full G-buffer there), and the NumPy twin of shaders/upsample.frag, guided by the full G-buffer.

A full-resolution pixel takes the 2x2 half-resolution samples around it, bilinear weights times
exp(-d / sigma), d the distance of the sample's surface point to the pixel's tangent plane over the pixel's
depth, sigma PLANE_SIGMA and DEPTH_STEPS of the 16-bit depth in quadrature; when every weight is below 1e-4
it takes the sample nearest the plane.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from service.render import packing
from service.scene.camera import Camera

# Plane distance (relative to depth) that weighs a half-resolution sample e^-1, with DEPTH_STEPS steps of
# the 16-bit depth (far/65535, over the pixel's depth) added in quadrature, what quantisation puts a sample
# of the same plane off it by (the stability suite's depth clusters, where far is 100-1000x the depth).
# A sample off the pixel's tangent plane is on another surface or across a crease, where AO changes fast:
# the tighter the better down to 0.002. Measured (rtao at half resolution, the bench views, pooled PSNR
# training / held-out; "oracle": the reference itself at the half texels, upsampled, what the upsample
# alone allows): 16 rays at 256² 0.02 (before) 37.62 / 37.58 dB (oracle 39.77 / 40.75), 0.01 37.84 /
# 37.78, 0.005 38.07 / 37.91, 0.003 38.20 / 37.94, 0.002 38.23 / 37.94 (oracle 40.80 / 41.58), 0.001
# 38.13 / 37.91, 0.0005 37.88 / 37.85 (too many pixels take the one nearest sample); held-out 4 / 8 / 32
# rays 33.92 / 35.94 / 38.82 -> 34.03 / 36.16 / 39.33, 16 rays at 512² 40.40 -> 40.95. (An older
# measurement, bench/limits.py, found 0.01-0.05 within 0.02 dB of each other; on this chart they are not.)
# A wider footprint (4x4 samples, a tent of radius 2) or a local-linear fit over it lost 1.5-2.8 dB on the
# oracle: it blurs.
# Tried and left: a looser sigma (0.02) for a sample whose normal is near the pixel's (mixed in by the
# normals' cosine^32: the same smooth surface, off the plane by its curvature), +0.13 dB training but +0.01
# held-out (16 rays, the a-trous retuned), for 20% more upsample (the tap's normal decoded: 512², medians of
# 15 frames, three runs in turn, bunny 3.98-4.57 -> 4.92-6.36 ms, cornell-box 3.75-4.08 -> 4.24-5.00). The
# stability suite's depth clusters (small boxes and a ball on a tile, each a fifth of the frame) prefer 0.02
# everywhere: the default's RMSE there 0.046 / 0.049 / 0.054 at 0.02, 0.055 / 0.059 / 0.063 at 0.002
# (clusters at 10, 100, 1000; docs/stability.md), the smooth sigma changing nothing there: what their crease
# and contact pixels lose, the bench views' (real meshes among them) gain.
PLANE_SIGMA = 0.002
DEPTH_STEPS = 1.0
# An orthographic view's plane distances are over ORTHO_DEPTH / its NDC y scale: the depth at which a 40 degree
# perspective frame is as tall as its own, where PLANE_SIGMA was measured, whatever the eye's distance (which
# an orthographic view leaves free). Over -z, half-resolution rtao on the built-in samples' orthographic views
# at 512² lost up to 8.5 dB with the eye 100x as far (cornell box; 0-3.8 the others); so, within 0.8 dB.
ORTHO_DEPTH = 1.0 / np.tan(np.radians(20.0))


def half_size(width: int, height: int) -> tuple[int, int]:
    """The half-resolution image for a full one: half each side, rounded up, at least 2 (the 2x2 lookup)."""
    return max(2, (width + 1) // 2), max(2, (height + 1) // 2)


def half_camera(cam: Camera) -> Camera:
    """The camera of the half-resolution AO pass: ``half_size`` pixels, with the NDC scale and offset that put
    the centre of its texel q on the centre ray of the full camera's texel 2q (each axis): the AO shaders
    rebuild a texel's point and project their samples with these, so the AO of texel q is the AO at full
    texel 2q, computed from that texel's exact G-buffer values. (The projection matrix is the full
    camera's: nothing is rasterised with this one.)"""
    w, h = half_size(cam.width, cam.height)
    scale, offset = [], []
    for full, half, s, o in ((cam.width, w, cam.scale[0], cam.offset[0]), (cam.height, h, cam.scale[1], cam.offset[1])):
        # ray(q) = ((q + 0.5) 2 / half - 1 - o') / s' must equal ((2q + 0.5) 2 / full - 1 - o) / s for every q
        s_half = s * full / (2 * half)
        scale.append(s_half)
        offset.append(1 / half - 1 - s_half / s * (1 / full - 1 - o))
    return replace(cam, width=w, height=h, scale=(scale[0], scale[1]), offset=(offset[0], offset[1]))


def downsampled(texels: np.ndarray) -> np.ndarray:
    """Texel 2q (clamped to the image) at texel q of a half_size image (row 0 at the top, as read back):
    shaders/downsample.frag's twin."""
    h, w = texels.shape[:2]
    hw, hh = half_size(w, h)
    rows, cols = np.minimum(2 * np.arange(hh), h - 1), np.minimum(2 * np.arange(hw), w - 1)
    return np.ascontiguousarray(texels[::-1][rows][:, cols][::-1])


def upsample(
    ao_half: np.ndarray,
    gbuffer: np.ndarray,
    cam: Camera,
    normal_encoding: str = "camera",
    plane_sigma: float = PLANE_SIGMA,
) -> np.ndarray:
    """(H,W) float AO from (h,w) ``ao_half`` in [0,1] (half texel q computed at full texel 2q); the full
    G-buffer (row 0 at the top) packed as the shaders pack it; ``cam`` the full-resolution camera."""
    return _upsampled(ao_half[..., None], gbuffer, cam, normal_encoding, plane_sigma, 1.0)[..., 0]


def upsample_bent(
    bent_half: np.ndarray,
    gbuffer: np.ndarray,
    cam: Camera,
    normal_encoding: str = "camera",
    plane_sigma: float = PLANE_SIGMA,
) -> np.ndarray:
    """(H,W,3) bent normals (not normalised, as the denoiser leaves them) from (h,w,3) ``bent_half``, with
    upsample's weights; 0 where nothing was drawn."""
    return _upsampled(bent_half, gbuffer, cam, normal_encoding, plane_sigma, 0.0)


def _upsampled(
    half: np.ndarray, gbuffer: np.ndarray, cam: Camera, normal_encoding: str, plane_sigma: float, background: float
) -> np.ndarray:
    h_full, w_full = gbuffer.shape[:2]
    h, w = half.shape[:2]
    # GL's texel rows run bottom-up: work in that frame, as the shader does, and flip back at the end
    g = gbuffer[::-1]
    vh = half[::-1]
    p = packing.reconstruct_positions(gbuffer, cam.far, cam.scale, cam.offset, cam.orthographic)[::-1]
    to_eye = None
    if normal_encoding == "view":
        to_eye = packing.pixel_to_eye(w_full, h_full, cam.scale, cam.offset, cam.orthographic)
    n = packing.unpack_normal_encoded(gbuffer, normal_encoding, to_eye)[::-1]
    ph = downsampled(p[::-1])[::-1]  # half texel q's point: the full texel 2q's
    bg_half = ~packing.unpack_mask(downsampled(gbuffer))[::-1]
    # orthographic: the depth at which a 40 degree perspective frame is as tall (the eye's distance is free)
    depth = ORTHO_DEPTH / cam.scale[1] if cam.orthographic else np.maximum(-p[..., 2], 1e-6)
    sigma = np.hypot(plane_sigma, DEPTH_STEPS * cam.far / packing.DEPTH_LEVELS / depth)
    ys, xs = np.mgrid[0:h_full, 0:w_full]
    uv_x, uv_y = xs * 0.5, ys * 0.5
    x0 = np.clip(np.floor(uv_x).astype(int), 0, w - 2)
    y0 = np.clip(np.floor(uv_y).astype(int), 0, h - 2)
    fx, fy = np.clip(uv_x - x0, 0, 1), np.clip(uv_y - y0, 0, 1)
    c = half.shape[2]
    total = np.zeros((h_full, w_full, c))
    wsum = np.zeros((h_full, w_full))
    best = np.full((h_full, w_full), 1e30)
    best_v = np.full((h_full, w_full, c), 1.0 if background else 0.0)
    for k in range(4):
        dx, dy = k & 1, k >> 1
        qx, qy = x0 + dx, y0 + dy
        valid = ~bg_half[qy, qx]
        dist = np.abs(np.einsum("...k,...k->...", n, ph[qy, qx] - p)) / depth
        v = vh[qy, qx]
        wb = (fx if dx else 1 - fx) * (fy if dy else 1 - fy)
        wt = np.where(valid, wb * np.exp(-dist / sigma), 0.0)
        total += v * wt[..., None]
        wsum += wt
        better = valid & (dist < best)
        best = np.where(better, dist, best)
        best_v = np.where(better[..., None], v, best_v)
    out = np.where((wsum > 1e-4)[..., None], total / np.maximum(wsum, 1e-30)[..., None], best_v)
    out = np.where(packing.unpack_mask(g)[..., None], out, background)
    return out[::-1]
