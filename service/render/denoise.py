"""The surface-aware denoiser that follows every AO pass (shaders/blur.frag) and its NumPy twin.

The filters themselves (their schedules, kernels and tuned constants, with the measurements) are in
service/render/filters.py and re-exported here. A tap's weight is the kernel's times how well the neighbour
lies on the centre pixel's surface: its distance to the centre's tangent plane (in units of ``plane`` x R),
normal similarity (``max(1e-4, n0.nq) ** (2 ** normal_squarings)``) and, for the ray-traced method, its 3-D
distance (``extent`` x R).

What the GL passes read is the AO pass's "guided" texel (AO, depth/far, the normal bytes; RGBA16), the one
fetch a tap that made the blur cheap (shaders/blur.frag has the measurements): the twin computes the same
weights from the packed G-buffer and rounds AO between passes to 16-bit codes as those targets do.
"""

from __future__ import annotations

import numpy as np

from service.render import packing
from service.render.filters import (
    ATROUS,
    BLUR,
    COARSE_STEP_OVER_R,
    EVEN_COS,
    FILTERS,
    NARROW,
    NINE,
    NORMAL_FLOOR,
    PHASE_FLOOR,
    SEVEN_TAPS,
    TILED,
    WIDE,
    Filter,
)

__all__ = [
    "ATROUS",
    "BLUR",
    "COARSE_STEP_OVER_R",
    "EVEN_COS",
    "FILTERS",
    "NARROW",
    "NINE",
    "NORMAL_FLOOR",
    "PHASE_FLOOR",
    "SEVEN_TAPS",
    "TILED",
    "WIDE",
    "Filter",
    "balanced_mean",
    "denoise",
    "filter_pass",
    "pass_result",
    "reach_texels",
    "tap_weight",
]


def tap_weight(
    p0: np.ndarray,
    n0: np.ndarray,
    pq: np.ndarray,
    nq: np.ndarray,
    kernel_weight: float | np.ndarray,
    radius: float,
    plane: float,
    normal_power: int,
    extent: float,
    quantum: float = 0.0,
    normal_floor: float = NORMAL_FLOOR,
    along: float | np.ndarray = 1.0,
) -> np.ndarray:
    """The weight blur.frag gives a neighbour at camera-space position ``pq`` with normal ``nq`` (..., 3)
    seen from the centre ``p0``, ``n0``: kernel x exp(-h² - r²) x max(1e-4, n0.nq)^power, with h the distance
    to the centre's tangent plane over plane x R and r the 3-D distance over extent x R (r = 0 if extent = 0),
    keeping ``along`` of its component along the centre's view ray (perspective: the ray through p0; 0 leaves
    the distance across it: Filter.extent_along)."""
    p0 = np.asarray(p0, dtype=np.float64)
    d = np.asarray(pq, dtype=np.float64) - p0
    h = (d * n0).sum(-1) / max(np.hypot(plane * radius, quantum), 1e-30)
    r2: float | np.ndarray = 0.0
    if extent > 0:
        dv = (d * p0).sum(-1) / np.maximum(np.linalg.norm(p0, axis=-1), 1e-30)
        r2 = ((d * d).sum(-1) - (1.0 - along * along) * dv * dv) / (extent * radius) ** 2
    c = np.maximum((np.asarray(nq, dtype=np.float64) * n0).sum(-1), normal_floor)
    return kernel_weight * np.exp(-h * h - r2) * c**normal_power


def _shifted(a: np.ndarray, dy: int, dx: int, fill: float | bool) -> np.ndarray:
    """b[r, c] = a[r + dy, c + dx], ``fill`` outside the image."""
    out = np.full_like(a, fill)
    h, w = a.shape[:2]
    if abs(dy) >= h or abs(dx) >= w:
        return out
    src_r = slice(max(dy, 0), h + min(dy, 0))
    dst_r = slice(max(-dy, 0), h + min(-dy, 0))
    src_c = slice(max(dx, 0), w + min(dx, 0))
    dst_c = slice(max(-dx, 0), w + min(-dx, 0))
    out[dst_r, dst_c] = a[src_r, src_c]
    return out


def _neighbour_weight(
    positions: np.ndarray,
    normals: np.ndarray,
    surface: np.ndarray,
    dx: int,
    dy: int,
    kernel_weight: float | np.ndarray,
    f: Filter,
    radius: float,
    samples: int,
    far: float,
    along: float | np.ndarray = 1.0,
) -> np.ndarray:
    """(H, W) weight of each pixel's neighbour (dx, dy) away (0 off the image or the surface)."""
    w = tap_weight(
        positions,
        normals,
        _shifted(positions, dy, dx, 0.0),
        _shifted(normals, dy, dx, 0.0),
        kernel_weight,
        radius,
        f.plane,
        f.normal_power,
        f.extent_for(samples),
        f.depth_steps * far / packing.DEPTH_LEVELS,
        f.normal_floor,
        along,
    )
    return np.where(_shifted(surface, dy, dx, False), w, 0.0)


def _along_share(
    normals: np.ndarray, surface: np.ndarray, direction: tuple[int, int], step: int, f: Filter
) -> float | np.ndarray:
    """The share of the along-ray distance each pixel's pass keeps (Filter.extent_along): its even share where
    every tap lies on a surface texel whose normal is within EVEN_COS of its own (blur.frag: even_share)."""
    share, even_share = f.extent_along(step)
    if even_share == share:
        return share
    even = np.ones(surface.shape, dtype=bool)
    for i in f.offsets:
        if i == 0:
            continue
        dx, dy = direction[0] * i * step, -direction[1] * i * step
        nq = _shifted(normals, dy, dx, 0.0)
        even &= _shifted(surface, dy, dx, False) & ((nq * normals).sum(-1) > EVEN_COS)
    return np.where(even, even_share, share)


def filter_pass(
    ao: np.ndarray,
    positions: np.ndarray,
    normals: np.ndarray,
    surface: np.ndarray,
    direction: tuple[int, int],
    step: int,
    f: Filter,
    radius: float,
    samples: int,
    far: float = 0.0,
    scale: tuple[float, float] = (1.0, 1.0),
) -> np.ndarray:
    """One pass of blur.frag over (H, W) ``ao`` with camera-space positions and normals (H, W, 3) and the
    surface mask, row 0 at the top. ``direction`` (1, 0) runs along a row; (0, 1) along a column (GL's +y is
    a row up; the kernel is symmetric, so the sign does not matter). Background pixels come out 1. ``scale``
    (the projection's x and y scale) places each pixel in the fade of a narrow kernel."""
    a = np.asarray(ao, dtype=np.float64)
    sums = np.zeros((5, *a.shape))  # sum w, w a, w x, w x², w x a (blur.frag: Sums)
    phases = np.zeros((2, 4, *a.shape))  # sum w, w a in each phase of the tile (phase_balance)
    kernel, narrow = f.kernels()
    if narrow is not None:
        share = packing.radius_share(positions, scale, (a.shape[1], a.shape[0]), radius, f.fade_texels)
    along = _along_share(normals, surface, direction, step, f)
    taps = {}  # offset -> (its weight, its AO)
    for i in f.offsets:
        dx, dy = direction[0] * i * step, -direction[1] * i * step
        k = kernel[abs(i)] if narrow is None else narrow[abs(i)] + (kernel[abs(i)] - narrow[abs(i)]) * share
        w = _neighbour_weight(positions, normals, surface, dx, dy, k, f, radius, samples, far, along)
        taps[i] = w, _shifted(a, dy, dx, 0.0)
    for i, (w, aq) in taps.items():
        if f.symmetric:  # taps i and -i weigh the less of the two (blur.frag: pair_weight; the centre its own pair)
            w = np.minimum(w, taps[-i][0])
        sums[:2] += (w, w * aq)
        if f.slope_ridge is not None:
            sums[2:] += (w * i, w * i * i, w * i * aq)
        if f.phase_balance:
            phases[:, i % 4] += (w, w * aq)
    out = balanced_mean(sums, phases) if f.phase_balance else pass_result(sums, f.ridge_for(samples))
    return np.where(surface, out, 1.0)


def balanced_mean(sums: np.ndarray, phases: np.ndarray) -> np.ndarray:
    """blur.frag's pass_result with PHASE_BALANCE: each phase's weight (phases[0], (4, ...)) capped at the
    median of the four (at least PHASE_FLOOR of the heaviest), the phases' means weighed by that; the plain
    mean where the capped weights vanish."""
    pw, pwa = phases
    tau = np.maximum((pw.sum(0) - pw.max(0) - pw.min(0)) * 0.5, PHASE_FLOOR * pw.max(0))
    scale = np.minimum(1.0, tau / np.maximum(pw, 1e-30))
    wb = (pw * scale).sum(0)
    mean = sums[1] / np.maximum(sums[0], 1e-30)
    return np.where(wb > 1e-6 * sums[0], (pwa * scale).sum(0) / np.maximum(wb, 1e-30), mean)


def pass_result(sums: np.ndarray, slope_ridge: float | None) -> np.ndarray:
    """blur.frag's pass_result from the sums (5, ...) of w, w a, w x, w x², w x a over the taps: the weighted
    mean, or with a ridge the local-linear fit's value at the centre (x = 0), within [0, 1]."""
    w = np.maximum(sums[0], 1e-30)
    mean = sums[1] / w
    if slope_ridge is None:
        return mean
    xm = sums[2] / w
    slope = (sums[4] / w - xm * mean) / (sums[3] / w - xm * xm + slope_ridge)
    return np.clip(mean - slope * xm, 0.0, 1.0)


def reach_texels(
    gbuffer: np.ndarray,
    far: float,
    scale: tuple[float, float],
    radius: float,
    orthographic: bool = False,
    size: tuple[int, int] | None = None,
) -> float:
    """The most texels R spans in a frame of the packed ``gbuffer`` (H, W, 4), on a grid of ``size`` (W, H;
    the G-buffer's own by default): at its nearest surface pixel, perspective, or anywhere, orthographic
    (blur.frag's texels_per_unit); 0 on background alone."""
    code = packing.nearest_code(gbuffer)
    if code >= packing.BACKGROUND_CODE:
        return 0.0
    depth = 1.0 if orthographic else code / packing.DEPTH_LEVELS * far
    return float(radius * packing.texels_per_unit(depth, scale, size or (gbuffer.shape[1], gbuffer.shape[0])))


def _code16(ao: np.ndarray) -> np.ndarray:
    """AO rounded to the 16-bit codes of the guided texels between passes."""
    return np.floor(np.clip(ao, 0.0, 1.0) * 65535 + 0.5) / 65535


def denoise(
    ao: np.ndarray,
    gbuffer: np.ndarray,
    far: float,
    scale: tuple[float, float],
    offset: tuple[float, float],
    f: Filter,
    radius: float,
    samples: int,
    normal_encoding: str = "camera",
) -> np.ndarray:
    """The whole filter over (H, W) AO in [0, 1] with the packed G-buffer it was computed from (row 0 at the
    top), as the pipeline runs it: intermediate passes kept as 16-bit codes (its RGBA16 guided texels), the
    last one quantised to 8 bits as read back. Returns float64 in [0, 1]."""
    h, w = ao.shape
    surface = packing.unpack_mask(gbuffer)
    positions = packing.reconstruct_positions(gbuffer, far, scale, offset)
    to_eye = packing.pixel_to_eye(w, h, scale, offset) if normal_encoding == "view" else None
    normals = packing.unpack_normal_encoded(gbuffer, normal_encoding, to_eye)
    f = f.for_depth_step(far / packing.DEPTH_LEVELS, radius)
    if f.narrow:
        f = f.for_reach(reach_texels(gbuffer, far, scale, radius))
    out = np.asarray(ao, dtype=np.float64)
    passes = f.passes()
    for k, (direction, step, pass_filter) in enumerate(passes):
        out = filter_pass(out, positions, normals, surface, direction, step, pass_filter, radius, samples, far, scale)
        if k < len(passes) - 1:
            out = _code16(out)
    return np.clip(np.floor(out * 255 + 0.5), 0, 255) / 255
