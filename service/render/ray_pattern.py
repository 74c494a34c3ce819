"""The directions of the AO rays (service/render/raytrace.py traces them): cosine-distributed by Malley's
method from a Hammersley set on the unit disk (stratified), randomised per point by a Cranley-Patterson
shift of the radial coordinate and a rotation about the normal, both from a counter-based hash of (seed,
point id), or for the pixels of a screen grid from a pattern across it (screen_randoms), so that the result
depends on neither chunking nor thread count; and the order in which a phased trace takes them
(progressive_order). The compiled loops that make the rays (service/render/ray_kernels.py) have these as
their NumPy twins."""

from __future__ import annotations

import math
from functools import cache

import numpy as np

_U64 = np.uint64
_TWO_NEG_24 = np.float32(1.0 / (1 << 24))


def splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser on a uint64 array: a counter-based generator, so point i's random numbers depend
    only on (seed, i) and never on how points are chunked or which thread runs them."""
    z = x + _U64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> _U64(30))) * _U64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> _U64(27))) * _U64(0x94D049BB133111EB)
    return z ^ (z >> _U64(31))


def uniform24(h: np.ndarray) -> np.ndarray:
    # Top 24 bits -> float32 in [0, 1), exactly representable (no rounding up to 1.0).
    return (h >> _U64(40)).astype(np.float32) * _TWO_NEG_24


def seed_key(seed: int) -> np.uint64:
    return splitmix64(np.array([seed & 0xFFFFFFFFFFFFFFFF], dtype=_U64))[0]


def point_randoms(seed: int, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(shift, angle) per point id: Cranley-Patterson shift of the radial coordinate in [0, 1) and rotation
    angle about the normal in [0, 2pi), both float32 (NumPy's float32 sin/cos are SIMD-vectorised: 0.14 ns
    against 3.1 ns a ray at 8 rays for float64, a quarter of the whole direction generation)."""
    h1 = splitmix64(ids.astype(_U64) ^ seed_key(seed))
    h2 = splitmix64(h1)
    return uniform24(h1), uniform24(h2) * np.float32(2.0 * math.pi)


# The pixels of a screen grid (rtao) take their (shift, rotation) from a pattern across the screen, not from the
# hash: pixel (x, y) at the point (x, y) R / SCREEN_PERIOD of the unit torus, R the rotation by SCREEN_TURN
# (radians), the whole pattern shifted by the seed's random offset (so a pixel's pair is uniform over seeds, and
# the estimate unbiased). Neighbouring pixels then hold well-spread pairs (a near-square lattice of about
# SCREEN_PERIOD^2 points per period, slowly drifting), so the denoiser's average over them is stratified across
# pixels as each pixel's rays are within it; white noise left blotches larger than the filter. Measured (rtao,
# bench views, training / held-out pooled PSNR, the hash before): 256², 4 rays 38.40 / 37.68 -> 39.33 / 38.71
# dB, 8 rays 40.40 / 39.93 -> 41.23 / 40.92, 16 rays 42.23 / 42.02 -> 42.74 / 42.64, 32 rays 43.90 / 43.90 ->
# 43.90 / 43.87; 512², 8 rays 41.86 / 42.30 -> 42.50 / 43.21; at half resolution 8 rays 36.79 / 36.33 -> 37.29 /
# 36.90, 16 rays 38.32 / 38.14 -> 38.58 / 38.43, 32 rays 39.36 / 39.51 -> 39.34 / 39.49; the cornell-box sample
# at 512², 8 rays, 40.75 -> 43.07 dB, its side walls' noise (one frame less the mean of 8 seeds) 8.58 -> 5.37
# thousandths RMS, the correlation over 8 rows 0.34 -> 0.24. Also measured at 8 / 16 rays (training): the
# period 3, 4, 6, 7 and turns 0.35-0.8 (in that sweep this one 41.23 / 42.78, 6 at 0.5 41.07 / 42.80); exactly periodic
# lattices (25, 21, 34 and 13 points: up to -1.5 dB at 16 rays, where the rotations of a Hammersley set 1/16
# turn apart resonate); interleaved gradient noise (Jimenez 2014) for both, 40.98 / 41.98, or for one of the
# pair beside the hash, 40.42 / 42.12. The error keeps a faint diagonal beat of the drift (at 6x contrast).
SCREEN_PERIOD = 5.0
SCREEN_TURN = 0.6


def screen_offsets(seed: int) -> tuple[float, float]:
    """The seed's random offset of the screen pattern: (shift, rotation in turns), each in [0, 1)."""
    h1 = seed_key(seed)
    h2 = splitmix64(np.array([h1], dtype=_U64))[0]
    return float(uniform24(np.array([h1]))[0]), float(uniform24(np.array([h2]))[0])


def screen_terms(seed: int) -> tuple[float, float, tuple[float, float]]:
    """What the compiled loop takes of the pattern: cos and sin of SCREEN_TURN over SCREEN_PERIOD, the seed's
    offsets."""
    return (
        math.cos(SCREEN_TURN) / SCREEN_PERIOD,
        math.sin(SCREEN_TURN) / SCREEN_PERIOD,
        screen_offsets(seed),
    )


def screen_randoms(seed: int, ids: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(shift, angle) per pixel id (row-major, ``width`` pixels a row) of the screen pattern (SCREEN_PERIOD):
    float32, the shift in [0, 1) and the angle in [0, 2pi), each floored to 24 bits as point_randoms' are."""
    c, s, (o_shift, o_turn) = screen_terms(seed)
    x = (ids % width).astype(np.float64)
    y = (ids // width).astype(np.float64)
    u = s * x + c * y + o_shift
    v = c * x - s * y + o_turn
    shift = np.floor((u - np.floor(u)) * (1 << 24)).astype(np.float32) * _TWO_NEG_24
    turn = np.floor((v - np.floor(v)) * (1 << 24)).astype(np.float32) * _TWO_NEG_24
    return shift, turn * np.float32(2.0 * math.pi)


def radical_inverse2(i: np.ndarray) -> np.ndarray:
    """Van der Corput radical inverse in base 2 of uint32 indices, as float64 in [0, 1)."""
    x = i.astype(np.uint32)
    x = ((x & 0x55555555) << 1) | ((x >> 1) & 0x55555555)
    x = ((x & 0x33333333) << 2) | ((x >> 2) & 0x33333333)
    x = ((x & 0x0F0F0F0F) << 4) | ((x >> 4) & 0x0F0F0F0F)
    x = ((x & 0x00FF00FF) << 8) | ((x >> 8) & 0x00FF00FF)
    x = (x << 16) | (x >> 16)
    return x.astype(np.float64) * (1.0 / 4294967296.0)


def hammersley_disk(rays: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Base pattern: Hammersley points (u_i, v_i) = ((i+0.5)/n, radical_inverse(i)), mapped to the disk by the
    equal-area polar map r = sqrt(u), phi = 2pi v. Returns u (float32, to be CP-shifted per point) and
    cos/sin(phi) (float32). A CP shift of v is a rotation about the normal, so it is applied to the tangent
    frame per point instead of per ray."""
    i = np.arange(rays)
    u = ((i + 0.5) / rays).astype(np.float32)
    phi = 2.0 * math.pi * radical_inverse2(i)
    return u, np.cos(phi).astype(np.float32), np.sin(phi).astype(np.float32)


@cache
def progressive_order(rays: int) -> np.ndarray:
    """(rays,) int64: the order in which a phased trace takes the directions of ``hammersley_disk(rays)``:
    greedy farthest points on the disk from the first, so that every leading part of it spreads over the
    hemisphere, while all of them together are still the one Hammersley set. (A pattern progressive by
    construction, the Sobol (0,2)-sequence, traced at 16 rays cost 0.5-0.7 dB pooled against Hammersley's
    16: bench views at 256², rtao at half resolution; this order loses nothing, cpu_methods.phased_ao.)"""
    u, cos_phi, sin_phi = hammersley_disk(rays)
    r = np.sqrt(u.astype(np.float64))
    xy = np.stack([r * cos_phi, r * sin_phi], axis=1)
    order = [0]
    gap = np.linalg.norm(xy - xy[0], axis=1)
    for _ in range(rays - 1):
        k = int(np.argmax(gap))
        order.append(k)
        gap = np.minimum(gap, np.linalg.norm(xy - xy[k], axis=1))
    out = np.array(order, dtype=np.int64)
    out.flags.writeable = False  # cached: shared by every caller
    return out


def frame_rows(n: np.ndarray, angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tangent T and bitangent B, as (3, N) rows in the dtype of ``n``, of the orthonormal frame about each
    unit normal of the (3, N) rows ``n``, rotated by ``angle`` about it. Branchless basis of Duff et al. 2017
    ("Building an Orthonormal Basis, Revisited"): no singularity."""
    nx, ny, nz = n
    one = n.dtype.type(1.0)
    sign = np.where(nz >= 0, one, -one)
    a = -one / (sign + nz)
    b = nx * ny * a
    t = (one + sign * nx * nx * a, sign * b, -sign * nx)
    bt = (b, sign + ny * ny * a, -ny)
    c, s = np.cos(angle).astype(n.dtype), np.sin(angle).astype(n.dtype)
    return np.stack([c * t[k] + s * bt[k] for k in range(3)]), np.stack([c * bt[k] - s * t[k] for k in range(3)])


def frames(normals: np.ndarray, angle: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthonormal (T, B, N) per unit normal of (N, 3) ``normals``, T and B rotated by ``angle`` about N."""
    t, b = frame_rows(np.ascontiguousarray(normals.T), angle)
    return t.T, b.T, normals
