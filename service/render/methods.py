"""The AO methods: what each needs from the pipeline, its quality presets and tuned defaults.

Every method estimates the same quantity (cosine-weighted obscurance within a radius R, 1 = open), reads
the same packed G-buffer, and is followed by a surface-aware denoiser (service/render/filters.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# Quality preset names, cheapest first; each method maps them to its own sample counts.
QUALITIES = ("low", "medium", "high", "ultra")


@dataclass(frozen=True)
class Method:
    name: str
    shader: str | None  # fragment shader of the AO pass; None for methods computed on the CPU
    presets: dict[str, int]  # quality name -> sample count
    default_preset: str
    params: dict[str, float] = field(default_factory=dict)  # tuned defaults, passed as u_<name> uniforms
    max_samples: int = 256
    description: str = ""
    blurred: bool = True  # False: the denoiser is skipped whatever the request says (the reference)
    denoiser: str = "blur"  # service/render/filters.py: FILTERS
    # a CPU method that traces from the rasterised surface: the G-buffer pass also writes the float view depth
    # and the triangles' own normals (job.RasterSurface)
    raster_surface: bool = False
    back_layer: bool = False  # the AO pass reads the back layer (one more raster pass, gbuffer_back.frag)
    second_peel: bool = False  # and the layer behind it, where the next solid begins (one more again)
    face_normals: bool = False  # the AO pass reads the triangles' own normals (a second G-buffer target)
    defines: tuple[tuple[str, int], ...] = ()  # compile-time constants of its shader (#define NAME value)
    steps_per_ray: int = 1  # samples a ray: the denoiser's noise follows rays = samples / steps_per_ray

    def rays(self, samples: int) -> int:
        return max(int(samples) // max(min(self.steps_per_ray, int(samples)), 1), 1)

    @property
    def default_samples(self) -> int:
        return self.presets[self.default_preset]


def hammersley_cosine(n: int) -> np.ndarray:
    """(n, 3) cosine-distributed unit directions about +z from a Hammersley set (Malley's method)."""
    i = np.arange(n)
    u = (i + 0.5) / n
    bits = i.astype(np.uint32)
    bits = ((bits << 16) | (bits >> 16)) & 0xFFFFFFFF
    bits = ((bits & 0x55555555) << 1) | ((bits & 0xAAAAAAAA) >> 1)
    bits = ((bits & 0x33333333) << 2) | ((bits & 0xCCCCCCCC) >> 2)
    bits = ((bits & 0x0F0F0F0F) << 4) | ((bits & 0xF0F0F0F0) >> 4)
    bits = ((bits & 0x00FF00FF) << 8) | ((bits & 0xFF00FF00) >> 8)
    v = bits.astype(np.float64) / 2**32
    r = np.sqrt(u)
    phi = 2 * np.pi * v
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.clip(1 - u, 0, 1))], axis=1)


def _radical_inverse(k: np.ndarray, base: int) -> np.ndarray:
    k = np.asarray(k, dtype=np.int64).copy()
    out = np.zeros(k.shape, dtype=np.float64)
    f = 1.0 / base
    while np.any(k > 0):
        out += f * (k % base)
        k //= base
        f /= base
    return out


def hemisphere_kernel(n: int) -> np.ndarray:
    """Sample offsets for the hemisphere method: cosine-distributed unit directions times a stratified
    length parameter t in (0, 1). The shader maps t to a length in units of R (``kernel_min``,
    ``kernel_power``: the classic kernel crowds lengths towards the centre with t²). t comes from a base-3
    radical inverse so that it is independent of the base-2 azimuth of the direction set."""
    dirs = hammersley_cosine(n)
    t = _radical_inverse(np.arange(n), 3) + 0.5 / max(n, 1)
    return (dirs * np.clip(t, 1e-3, 1.0)[:, None]).astype(np.float32)


# Every method's `samples` counts depth-buffer fetches a pixel (rays a pixel for the CPU methods), so
# presets of equal name cost about the same. Tuned defaults come from bench/tune.py (RMSE against the
# ray-traced reference over the training scenes; bench/tuning_results.json) - rerun it after changing a shader.
HEMISPHERE = Method(
    name="hemisphere",
    shader="ao_hemisphere.frag",
    presets={"low": 8, "medium": 16, "high": 32, "ultra": 64},
    default_preset="medium",
    params={"bias": 0.0, "kernel_min": 0.475, "kernel_power": 0.5, "range": 0.875},
    description="normal-oriented hemisphere kernel with a tiled rotation noise (Crytek/LearnOpenGL style)",
)

HBAO = Method(
    name="hbao",
    shader="ao_hbao.frag",
    presets={"low": 8, "medium": 16, "high": 32, "ultra": 64},
    default_preset="medium",
    params={"bias": 0.0, "radius_scale": 1.0, "falloff": 0.2375, "power": 0.75},
    denoiser="nine",  # the blur's 9 taps where R spans many texels, against its grain (denoise.NINE)
    description="horizon-based AO (Bavoil & Sainz 2008), cosine-weighted: 1 - sin² of the horizon per "
    "direction (the pairs drawn by their weight, the step where an occluder leaves R bisected, a solid guessed "
    "behind one beyond R); "
    "directions x steps = 2x4, 2x8, 4x8, 8x8 for 8/16/32/64 samples",
)

GTAO = Method(
    name="gtao",
    shader="ao_gtao.frag",
    presets={"low": 8, "medium": 16, "high": 32, "ultra": 64},
    default_preset="medium",
    params={"radius_scale": 1.1875, "falloff": 0.05, "thickness": 0.5, "power": 1.125},
    denoiser="wide",  # its AO pass costs more: a wide iteration before the blur fits a third of it (denoise.WIDE)
    description="ground-truth-based AO (Jimenez et al. 2016, after XeGTAO): slices drawn by their weight x 2 "
    "horizons (the step "
    "where an occluder leaves R bisected, a solid guessed behind one beyond R), analytic cosine-weighted arc "
    "integral; slices x steps a side = "
    "1x4, 1x8, 2x8, 4x8 for 8/16/32/64 samples",
)

SSRT = Method(
    name="ssrt",
    shader="ao_ssrt.frag",
    # An even number of rays a preset (Hammersley's set then holds each ray's opposite in azimuth). Medium was
    # 3 rays (24 samples): 0.97x the frame of 4 and 0.64 dB below it held-out (256², one interleaved run: 33.5
    # against 34.5 ms, 35.39 against 36.03 dB), and its estimate on a crease's pixels changed with the 4x4
    # rotation more than the blur could take off there: dotted lines along the cornell-box sample's 45-degree
    # room edges (the per-phase means of the error along them spread +-25 thousandths, +-3 with 4 rays).
    presets={"low": 16, "medium": 32, "high": 48, "ultra": 64},
    default_preset="medium",
    denoiser="tiled",  # its jitter and rotation follow the 8x8 super-tile (denoise.TILED)
    params={"bias": 0.0, "max_thickness": 1000.0, "min_thickness": 1.0, "power": 0.875},
    max_samples=512,
    back_layer=True,
    second_peel=True,
    face_normals=True,
    defines=(("BACK_LAYER", 1), ("SECOND_PEEL", 1)),
    steps_per_ray=8,
    description="screen-space ray-traced AO: cosine rays marched against the G-buffer and a back-face depth "
    "layer (one more raster pass), a ray blocked where a point lies inside a solid, about the triangles' own "
    "normals; rays x steps = 2x8, 4x8, 6x8, 8x8 for 16/32/48/64 samples",
)

RTAO = Method(
    name="rtao",
    shader=None,
    presets={"low": 4, "medium": 8, "high": 16, "ultra": 32},
    default_preset="medium",
    params={"offset": 0.001},
    max_samples=256,
    denoiser="atrous",
    raster_surface=True,
    description="ray-traced AO on the CPU (Embree), few rays a pixel from the rasterised point (float depth) "
    "about the triangle's own normal (as the reference), then an edge-aware a-trous filter",
)

REFERENCE = Method(
    name="reference",
    shader=None,
    presets={"low": 64, "medium": 256, "high": 512, "ultra": 1024},
    default_preset="medium",
    max_samples=1024,
    blurred=False,
    description="ground truth: a primary ray per pixel centre and many cosine-distributed AO rays (Embree, "
    "CPU), geometric normal facing the camera; deterministic",
)

METHODS: dict[str, Method] = {m.name: m for m in (HEMISPHERE, HBAO, GTAO, SSRT, RTAO, REFERENCE)}


def noise_texture(size: int = 4, seed: int = 1234) -> np.ndarray:
    """(size, size, 2) uint8 rotation vectors in the tangent plane, fixed so images are deterministic."""
    rng = np.random.default_rng(seed)
    angles = rng.permutation(size * size) / (size * size) * 2 * np.pi + rng.uniform(0, 0.1)
    v = np.stack([np.cos(angles), np.sin(angles)], axis=1).reshape(size, size, 2)
    return np.clip(np.floor((v * 0.5 + 0.5) * 255 + 0.5), 0, 255).astype(np.uint8)


# The step jitter of hbao and gtao, and the turn of the hemisphere's kernel lengths, tile 64x64 (the rotation
# keeps its 4x4 tile, which the blur's 4-wide box cancels). With a 4x4 jitter tile too, each of the 16 rotations
# marched with one fixed ladder of steps, so where a march meets an occluder the tile's average changed in a
# staircase with the distance to it: streaks on the cornell-box sample's grazing side walls, double bands along
# its back wall, hatching in its ceiling corners (512², R 61-97 texels). Jitter that differs from tile to tile
# breaks the ladders up; what the blur leaves is a fine grain where a march crosses an occluder, not a pattern.
# An 8x8 super-tile with a pass averaging its phases (ssrt's until its wide iteration, shaders/packing.glsl:
# tile_phase) removes both, but that pass costs 9-12 ms at 512² on llvmpipe. Measured at 256² (54 views;
# training / held-out pooled PSNR), hbao 23.48 / 23.12 -> 23.55 / 23.12 dB, gtao 24.18 / 23.98 -> 24.10 / 24.00,
# the hemisphere 23.57 / 24.00 -> 23.54 / 23.98; a Bayer base with the jitter shifted up to 1/16 or 1/4 of a
# step kept the streaks (and the hemisphere's lengths turned by at most one stratum, 1/samples, its striations);
# void-and-cluster blue noise left as much grain as this. Within each 8x8 super-tile the four 4x4 blocks now
# hold one block's values shifted by 0, 1/4, 2/4 and 3/4 (in an order drawn per super-tile), so the four pixels
# that share a rotation there take four stratified jitters, which the blur's 8-pixel box and gtao's wide
# iteration average (step_jitter). The noise, one frame less the mean of 8 with the tile rolled (the four
# samples at 512², cornell-box / stairs / still-life / crease, RMS of its 9-33 pixel band in the worst 33-pixel
# window, thousandths): the hemisphere 5.1 / 3.7 / 3.8 / 3.7 -> 3.7 / 3.6 / 3.3 / 3.1, hbao 6.7 / 4.9 / 4.7 /
# 2.6 -> 6.0 / 4.5 / 3.8 / 2.3, gtao 5.4 / 5.8 / 3.1 / 2.2 -> 5.0 / 5.1 / 3.9 / 2.2 (the noise's RMS 1-8% lower
# but gtao's stairs, +1%); two other draws of the order: within 0.4 of these but hbao's cornell-box (5.9, 7.1).
# Pooled PSNR at 256² (54 views, training / held-out): the hemisphere 23.547 / 23.979 -> 23.542 / 23.977 dB,
# hbao 23.817 / 23.431 -> 23.828 / 23.429, gtao 24.158 / 24.787 -> 24.182 / 24.768.
# Within a block the jitters were then 16 consecutive R2 values along the curve, paired with the rotations in
# no particular order; they are now a lattice of 1/16 paired as Hammersley's set (step_jitter), so that each
# quarter of the rotations meets each quarter of the jitters, and the super-tile shifts it by u / 16. The
# noise on the cornell-box sample at 512² (tests/gl/test_jitter.py: _noise_of; RMS, the worst window's blotch,
# thousandths; and, as a spread, three other draws of the super-tiles' order, before / after): the hemisphere
# 4.52, 3.80 -> 4.04, 3.32 (3.83-4.05 -> 3.43-3.51), hbao 3.94, 5.94 -> 3.64, 5.25 (5.10-6.58 -> 4.39-5.45),
# gtao 3.74, 4.70 -> 3.73, 4.60 (4.70-6.08 -> 4.82-6.01); the side walls' streak coherence, grain and streaks
# (its tests) the hemisphere 0.552, 7.89, 6.58 -> 0.550, 7.80, 6.49, hbao 0.409, 6.79, 5.48 -> 0.404, 6.85, 5.56,
# gtao 0.263, 6.90, 5.73 -> 0.214, 7.02, 5.87; pooled PSNR at 256² within 0.02 dB, the four samples at 512²
# within 0.1 dB (docs/samples.md).
JITTER_TILE = 64
SUPER_TILE = 8  # the stratified jitter's super-tile: two 4x4 blocks a side
_R2_A2 = 0.5698402909980532  # the plastic constant's R2 sequence, second coordinate (Roberts 2018)


def _hilbert_index(x: np.ndarray, y: np.ndarray, n: int) -> np.ndarray:
    """Distance along the Hilbert curve filling an n x n grid (n a power of 2) of the cells (x, y)."""
    x, y = x.copy(), y.copy()
    d = np.zeros_like(x)
    s = n // 2
    while s > 0:
        rx = (x & s) > 0
        ry = (y & s) > 0
        d += s * s * ((3 * rx) ^ ry)
        # rotate the quadrant so the curve's next level runs the same way
        flip = ~ry & rx
        x = np.where(flip, s - 1 - x, x)
        y = np.where(flip, s - 1 - y, y)
        x, y = np.where(~ry, y, x), np.where(~ry, x, y)
        s //= 2
    return d


def _bit_reversed(i: np.ndarray, bits: int) -> np.ndarray:
    out = np.zeros_like(i)
    for b in range(bits):
        out |= ((i >> b) & 1) << (bits - 1 - b)
    return out


def rotation_ranks() -> np.ndarray:
    """(4, 4) rank 0..15 of each pixel's rotation angle in the 4x4 tile (:func:`noise_texture`, as decoded)."""
    r = noise_texture().astype(np.float64) / 255 * 2 - 1
    angle = np.mod(np.arctan2(r[..., 1], r[..., 0]), 2 * np.pi).ravel()
    ranks = np.empty(16, dtype=np.int64)
    ranks[np.argsort(angle)] = np.arange(16)
    return ranks.reshape(4, 4)


def step_jitter(size: int = JITTER_TILE, seed: int = 1234) -> np.ndarray:
    """(size, size) step jitter in [0, 1) for pixel [y % size, x % size]. In each 4x4 block the 16 values are
    a lattice of 1/16 paired with the block's rotations as Hammersley's set: the rotation of rank r takes the
    stratum whose index is r's 4 bits reversed, so that each 1/4 of the rotations (in angle) meets each 1/4 of
    the jitters once (as each 1/2 x 1/8, 1/8 x 1/2, ...), and a block averages the (rotation, jitter) plane
    evenly. Each 8x8 super-tile shifts its lattice by u / 16 (the R2 sequence along a Hilbert curve over the
    super-tiles, as XeGTAO draws its noise), and its four blocks by 0, 1/4, 2/4 and 3/4 more, in an order
    drawn per super-tile (fixed by ``seed``), so that the four pixels of a rotation there take four stratified
    values, and no two blocks repeat."""
    strata = _bit_reversed(rotation_ranks(), 4) / 16.0
    n = size // SUPER_TILE
    sy, sx = np.mgrid[0:n, 0:n]
    shift = np.mod(0.5 + _hilbert_index(sx, sy, n) * _R2_A2, 1.0) / 16.0
    rng = np.random.default_rng(seed)
    half = SUPER_TILE // 2
    out = np.empty((size, size))
    for ty in range(n):
        for tx in range(n):
            for (dy, dx), k in zip(((0, 0), (0, half), (half, 0), (half, half)), rng.permutation(4), strict=True):
                y, x = ty * SUPER_TILE + dy, tx * SUPER_TILE + dx
                out[y : y + half, x : x + half] = np.mod(strata + shift[ty, tx] + k / 4, 1.0)
    return out


def noise_tile() -> np.ndarray:
    """(JITTER_TILE, JITTER_TILE, 4) uint8, the AO passes' u_noise: the 4x4 rotations (:func:`noise_texture`)
    tiled in RG, hbao's and gtao's step jitter (:func:`step_jitter`) in B."""
    tile = np.zeros((JITTER_TILE, JITTER_TILE, 4), np.uint8)
    tile[..., :2] = np.tile(noise_texture(), (JITTER_TILE // 4, JITTER_TILE // 4, 1))
    tile[..., 2] = np.clip(np.floor(step_jitter() * 255 + 0.5), 0, 255)
    tile[..., 3] = 255
    return tile
