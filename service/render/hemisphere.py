"""NumPy twin of shaders/ao_hemisphere.frag (the AO pass before the denoiser), for tests: the same kernel,
per-pixel kernel frame (packing.noise_frame) and length jitter (methods.step_jitter), depth test at the
fetched texel's centre and range check (its depth offset halved for a surface seen edge-on), term for term,
in float64 (the shader's float32 flips a sample's test on a few pixels in a thousand)."""

from __future__ import annotations

import numpy as np

from service.render import packing
from service.render.methods import JITTER_TILE, hemisphere_kernel, noise_tile

EDGE_DEPTH_SHARE = 0.5  # ao_hemisphere.frag: EDGE_DEPTH_SHARE


def _smoothstep(x: np.ndarray) -> np.ndarray:
    t = np.clip(x, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def hemisphere_ao(
    gbuffer: np.ndarray,
    far: float,
    scale: tuple[float, float],
    offset: tuple[float, float],
    radius: float,
    samples: int,
    params: dict[str, float],
) -> np.ndarray:
    """(H, W) AO in [0, 1] (1 off the surface) of a packed camera-encoded perspective G-buffer (row 0 at the
    top), as the hemisphere's AO pass computes it with the tuned ``params`` (bias, kernel_min, kernel_power,
    range)."""
    g = gbuffer[::-1]  # GL rows: y up, as gl_FragCoord and the noise tiling count them
    h, w = g.shape[:2]
    mask = packing.unpack_mask(g)
    pos = packing.reconstruct_positions(gbuffer, far, scale, offset)[::-1]
    nrm = packing.unpack_normal(g)
    tile = noise_tile().astype(np.float64) / 255  # (64, 64, 4): [y % 64, x % 64]
    ys, xs = np.nonzero(mask)
    p, n = pos[ys, xs], nrm[ys, xs]
    texel = tile[ys % JITTER_TILE, xs % JITTER_TILE]
    tbn = packing.noise_frame(n, texel[:, :2] * 2 - 1)
    jitter = texel[:, 2]
    origin = p + n * (params["bias"] * radius)
    sc, of, size = np.asarray(scale), np.asarray(offset), np.array([w, h], dtype=np.float64)
    occlusion = np.zeros(len(p))
    for k in hemisphere_kernel(samples).astype(np.float64):
        kt = np.linalg.norm(k)
        t = np.maximum(np.mod(kt + jitter, 1.0), 1e-3)
        length = params["kernel_min"] + (1 - params["kernel_min"]) * t ** params["kernel_power"]
        d = tbn @ (k / kt)
        s = origin + d * (length * radius)[:, None]
        ok = s[:, 2] < 0
        tc = (sc * s[:, :2] / np.where(ok, -s[:, 2], 1.0)[:, None] + of) * 0.5 * size + 0.5 * size
        ok &= np.all(tc >= 0, axis=1) & (tc[:, 0] < w) & (tc[:, 1] < h)
        q = np.where(ok[:, None], np.floor(tc), 0).astype(int)
        ok &= mask[q[:, 1], q[:, 0]]
        occ_p = pos[q[:, 1], q[:, 0]]
        ok &= ((occ_p - p) * n).sum(1) > ((s - p) * n).sum(1)
        # the range check's depth offset, halved where the occluder's surface is seen edge-on and faces p
        dlt = occ_p - p
        dlt[:, 2] *= packing.edge_on_share(nrm[q[:, 1], q[:, 0]], occ_p, dlt, EDGE_DEPTH_SHARE)
        dist = np.maximum(np.linalg.norm(dlt, axis=1), 1e-12)
        occlusion += np.where(ok, _smoothstep(params["range"] * radius / dist), 0.0)
    out = np.ones((h, w))
    out[ys, xs] = 1 - occlusion / max(samples, 1)
    return out[::-1]
