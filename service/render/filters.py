"""The surface-aware denoiser's filters (the passes after every AO pass, shaders/blur.frag): each a schedule
and its tuned constants, with what they buy and cost; their NumPy twin is service/render/denoise.py.

A filter is a schedule of separable passes (horizontal then vertical, at a tap spacing per iteration) of
one shader. A tap's weight is the kernel's times how well the neighbour lies on the centre pixel's surface:
its distance to the centre's tangent plane (in units of ``plane`` x R), normal similarity
(``max(1e-4, n0.nq) ** (2 ** normal_squarings)``) and, for the ray-traced method, its 3-D distance
(``extent`` x R).

- ``blur`` (the screen-space methods): one iteration of 5 taps weighed 1/2, 1, 1, 1, 1/2, within 0.5 R. Any
  4 consecutive pixels of the 4x4-tiled rotation noise hold each of its 4 columns (rows) once, and this
  kernel is the mean of two such windows, so on a plane (where R spans more than a few pixels) it removes the
  tile's pattern exactly (the Gaussian it replaces left a regular dither). Where R spans 32 texels and more
  at a pixel, its kernel fades to 7 taps (1, 1, 1, 2, 1, 1, 1: the tile cancelled as well, and twice the
  pixels against the grain 16 samples leave near contacts), ``nine`` (hbao's) to 9 (1/2, 1, ..., 1, 1/2: four
  times the pixels); ``BLUR`` says what they buy and cost.
  ``wide`` (gtao's, whose AO pass costs more) runs an iteration of 5 taps 4 pixels apart before 7 taps (1, 1,
  1, 2, 1, 1, 1), fading in the same way, against the blotches its noise leaves there (``WIDE``); ``tiled``
  (ssrt's) 5 taps 4 pixels apart whose pairs weigh alike, then 5 taps (``TILED``). The GL
  passes read the step-1 iteration blocked, two or four pixels a fragment (shaders/blur.frag).
- ``atrous`` (``rtao``): an edge-aware a-trous wavelet filter (Dammertz et al. 2010, as real-time ray
  tracers denoise): 3 iterations of the 5-tap B3 spline at spacings 1, 2, 4 (a 29-pixel footprint; at half
  resolution 2 iterations, 1 and 2, with a wider extent: ``half_steps``, measured where it is set). Its
  3-D extent shrinks with the ray count as extent / sqrt(rays): fewer rays, more noise, a wider blur is
  worth its bias; measured (bench views, 256², against the truth) the best extent was about 0.14 R at 8 rays,
  0.2 R at 4 and 0.28 R at 2. Each of its passes takes a weighted straight-line fit's value at the centre,
  not the weighted mean (``slope_ridge``): the mean biased concave creases open.

The numbers were chosen against the ray-traced reference on the bench views (the measurements are quoted
here and in shaders/blur.frag); bench/tune.py tunes the methods' own parameters with these filters on.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from service.render import packing

NORMAL_FLOOR = 1e-4  # the floor of n0.nq before the power (u_normal_floor; 1 turns the normal weight off)
# Where the 16-bit depth step (far/65535) is this large a part of R, the AO pass cannot resolve the surface
# (its positions are off by a sizeable part of R) and its error is quantisation noise in patches larger than
# the blur: a filter with a `coarse` schedule then runs it (wider, and without the normal weight, which kept
# that noise from averaging across the small objects' creases). Measured on the stability suite's depth
# clusters (docs/stability.md; hemisphere / hbao / gtao RMSE): step/R 0.6 (the cluster at 1): 0.058 / 0.083 /
# 0.080 -> 0.049 / 0.071 / 0.069; step/R 6 (at 0.1): 0.168 / 0.167 / 0.163 -> 0.132 / 0.139 / 0.141 (the
# relative-depth blur before the surface-aware one: 0.051 / 0.072 / 0.070 and 0.130 / 0.138 / 0.139). From
# step/R 0.06 down (the accuracy chart's views: at most 0.0011) nothing changes.
COARSE_STEP_OVER_R = 0.25
# A pass's taps lie on the centre's surface, for Filter.along_shares' even share, where every one is a surface
# texel whose normal's cosine to the centre's is above this (blur.frag: EVEN_COS): no crease or edge within it.
EVEN_COS = 0.95


@dataclass(frozen=True)
class Filter:
    name: str
    kernel: tuple[float, ...]  # weight of tap |k| for k = 0 .. the largest offset
    steps: tuple[int, ...]  # tap spacing of each iteration: a horizontal then a vertical pass each
    plane: float  # tangent-plane distance scale, fraction of R
    normal_squarings: int  # normal similarity to the power 2 ** normal_squarings
    depth_steps: float = 0.0  # plane distance tolerance in steps of the 16-bit depth, added in quadrature
    extent: float = 0.0  # 3-D distance scale, fraction of R; 0 = none
    extent_per_sample: bool = False  # the extent is for 1 sample a pixel and shrinks as samples^-1/2
    # (step, share, even share): the share of a tap's distance along the centre's view ray that the 3-D extent
    # keeps in the iteration at that step (blur.frag: u_extent_along; 0: the distance across the ray alone), and
    # where every tap of the pass lies on the centre's surface, their normals within EVEN_COS of its own
    # (u_extent_along_even); 1 and 1 in the other iterations. Measured at ATROUS.
    along_shares: tuple[tuple[int, float, float], ...] = ()
    coarse_steps: tuple[int, ...] = ()  # the schedule where the depth step is coarse (COARSE_STEP_OVER_R); () none
    normal_floor: float = NORMAL_FLOOR
    offsets: tuple[int, ...] = (-2, -1, 0, 1, 2)  # the taps, in steps (shaders/blur.frag: TAP_OFFSETS)
    half_steps: tuple[int, ...] = ()  # the schedule at half resolution (ao_resolution "half"); () the same
    half_extent: float = 0.0  # and its 3-D extent there; 0 the same
    # With a narrow kernel (weights of |k| = 0, 1, ..., zero past its taps) a pixel's kernel fades from it,
    # where R spans up to fade_texels[0] texels at its depth, to ``kernel`` from fade_texels[1]: both scaled
    # to unit sum first, so that the mix of two kernels that cancel the 4x4 tile cancels it too.
    narrow: tuple[float, ...] = ()
    fade_texels: tuple[float, float] = (0.0, 0.0)
    # With a ridge, a pass's result is the value at the centre of a weighted straight-line fit of AO against
    # the tap's offset (in taps), its slope's denominator plus the ridge (in taps²), not the weighted mean:
    # the two differ where the surface weights keep one side alone, as at a concave crease (measured at
    # ATROUS). For 1 sample a pixel with extent_per_sample (shrinking as samples^-1/2, as the noise does);
    # None: the mean.
    slope_ridge: float | None = None
    # Iterations before ``steps`` that run only where R spans many texels (``wide_filter``): each of their
    # passes fades in from the centre tap alone (no change) where R spans up to wide_fade[0] texels to
    # ``wide_kernel`` (taps -k .. k) from wide_fade[1], its result a straight-line fit with ``wide_ridge``;
    # where no pixel of a frame reaches the fade they are not run (for_reach).
    wide_steps: tuple[int, ...] = ()
    wide_kernel: tuple[float, ...] = (1.0,)
    wide_ridge: float | None = None
    wide_fade: tuple[float, float] = (0.0, 0.0)
    # Step-1 passes: each phase of the 4x4 tile (the tap's offset mod 4) weighs at most the median phase's
    # weight (blur.frag: pass_result), so the tile cancels where the surface weights keep one side alone.
    phase_balance: bool = False
    # Taps k and -k weigh the less of their two weights (blur.frag: pair_weight); wide_symmetric: so do the
    # wide iterations' (the straight-line fit then needs no ridge: its taps lie evenly about the centre).
    symmetric: bool = False
    wide_symmetric: bool = False

    def __post_init__(self) -> None:
        if len(self.kernel) != max(abs(k) for k in self.offsets) + 1:
            raise ValueError(f"filter {self.name}: a kernel weight for each |offset| 0 .. {max(self.offsets)}")
        if self.narrow and (len(self.narrow) > len(self.kernel) or not 0 <= self.fade_texels[0] < self.fade_texels[1]):
            raise ValueError(f"filter {self.name}: a narrow kernel no longer than its kernel, and a fade range")
        if self.phase_balance and (self.steps != (1,) or self.slope_ridge is not None):
            raise ValueError(f"filter {self.name}: the phases balance in step-1 passes that take the mean")
        if self.wide_steps and not 0 <= self.wide_fade[0] < self.wide_fade[1]:
            raise ValueError(f"filter {self.name}: wide steps fade in over a range of texels")
        if self.symmetric and sorted(self.offsets) != sorted(-k for k in self.offsets):
            raise ValueError(f"filter {self.name}: symmetric pairs need offsets symmetric about 0")

    def kernels(self) -> tuple[np.ndarray, np.ndarray | None]:
        """The weights of |k| as the passes read them: the kernel, and the narrow one padded to its length
        (None without); with a narrow kernel both scaled to unit sum over the taps."""
        if not self.narrow:
            return np.asarray(self.kernel, dtype=np.float64), None
        narrow = np.zeros(len(self.kernel))
        narrow[: len(self.narrow)] = self.narrow
        wide = np.asarray(self.kernel, dtype=np.float64)
        taps = np.abs(np.asarray(self.offsets))
        return wide / wide[taps].sum(), narrow / narrow[taps].sum()

    @property
    def normal_power(self) -> int:
        return 2**self.normal_squarings

    def extent_along(self, step: int) -> tuple[float, float]:
        """The shares of the distance along the centre's view ray that the 3-D extent keeps in an iteration at
        ``step``, and where the pass's taps all lie on the centre's surface (``along_shares``; 1, 1 else)."""
        for k, share, even in self.along_shares:
            if k == step:
                return share, even
        return 1.0, 1.0

    @property
    def even_along(self) -> bool:
        """Whether a pass tells where its taps all lie on the centre's surface (blur.frag: EVEN_ALONG)."""
        return any(share != even for _, share, even in self.along_shares)

    def extent_for(self, samples: int) -> float:
        if self.extent <= 0:
            return 0.0
        return self.extent / math.sqrt(max(int(samples), 1)) if self.extent_per_sample else self.extent

    def ridge_for(self, samples: int) -> float | None:
        """The slope's ridge at ``samples`` a pixel (None: the pass takes the weighted mean)."""
        if self.slope_ridge is None or not self.extent_per_sample:
            return self.slope_ridge
        return self.slope_ridge / math.sqrt(max(int(samples), 1))

    def for_resolution(self, ao_scale: float) -> Filter:
        """The filter as run on AO at ``ao_scale`` of the frame's resolution: at half, its half schedule."""
        if ao_scale >= 1.0 or not self.half_steps:
            return self
        # (no along_shares there: at half resolution both of ATROUS's lost, measured where it sets them)
        return dataclasses.replace(self, steps=self.half_steps, extent=self.half_extent or self.extent, along_shares=())

    def for_depth_step(self, step: float, radius: float) -> Filter:
        """The filter as run where the 16-bit depth step is ``step`` (far/65535) and the radius ``radius``:
        itself, or its coarse schedule without the normal weight where step >= COARSE_STEP_OVER_R x R."""
        if not self.coarse_steps or step < COARSE_STEP_OVER_R * radius:
            return self
        coarse = dataclasses.replace(
            self, steps=self.coarse_steps, normal_floor=1.0, wide_steps=(), phase_balance=False
        )
        return coarse.narrow_only()  # (the coarse schedule was measured with the narrow kernel)

    def for_reach(self, texels: float) -> Filter:
        """The filter as run where R spans at most ``texels`` texels (at the frame's nearest surface): its
        narrow kernel alone where no pixel reaches the fade, and no wide iterations where none reaches theirs:
        the same result for less (blur.frag's fade is 0 there; a margin keeps float rounding out of it)."""
        f = self.without_wide() if self.wide_steps and texels < self.wide_fade[0] * (1 - 1e-3) else self
        return f.narrow_only() if f.narrow and texels < f.fade_texels[0] * (1 - 1e-3) else f

    def narrow_only(self) -> Filter:
        """The filter with its narrow kernel alone (itself without one)."""
        if not self.narrow:
            return self
        k = len(self.narrow) - 1
        return dataclasses.replace(self, kernel=self.narrow, offsets=tuple(range(-k, k + 1)), narrow=())

    def wide_filter(self) -> Filter:
        """The wide iterations as a filter of their own: their kernel, fading in from the centre tap alone."""
        k = len(self.wide_kernel) - 1
        return dataclasses.replace(
            self,
            steps=self.wide_steps,
            kernel=self.wide_kernel,
            offsets=tuple(range(-k, k + 1)),
            narrow=(1.0,),
            fade_texels=self.wide_fade,
            slope_ridge=self.wide_ridge,
            wide_steps=(),
            phase_balance=False,
            symmetric=self.wide_symmetric,
            along_shares=(),
        )

    def without_wide(self) -> Filter:
        return dataclasses.replace(self, wide_steps=())

    def stages(self) -> list[Filter]:
        """The filters run in turn: the wide iterations first, as a filter of their own, then the rest."""
        return [self.wide_filter(), self.without_wide()] if self.wide_steps else [self]

    def passes(self) -> list[tuple[tuple[int, int], int, Filter]]:
        """(direction, step, the pass's filter) of each pass, in order (the stages'); direction (1, 0) runs
        along rows."""
        return [(d, s, f) for f in self.stages() for s in f.steps for d in ((1, 0), (0, 1))]


# The blur's 3-D extent (0.5 R) matters where R spans few pixels: the stability suite's small depth
# clusters at 10 and 100 units, hemisphere RMSE 0.070 -> 0.061 and 0.088 -> 0.073 (the relative-depth blur
# it replaced: 0.063, 0.087); the training views' pooled PSNR is unchanged.
NARROW = Filter(
    "blur",
    kernel=(1.0, 1.0, 0.5),
    steps=(1,),
    plane=0.05,
    normal_squarings=2,
    depth_steps=1.0,
    extent=0.5,
    coarse_steps=(1, 2),
)
# Where R spans many texels, one 5-tap pass leaves a fine grain of the 16 samples a pixel near contacts (the
# cornell-box sample's side walls at 512², R 61-97 texels). A wider kernel that still cancels the 4x4 tile
# averages more pixels: 7 taps weighed 1, 1, 1, 2, 1, 1, 1 (the mean of the two 4-wide windows that end at the
# centre) or 9 taps weighed 1/2, 1, ..., 1, 1/2 (of two 8-wide windows), and so does any mix of a wide kernel
# and the 5 taps. It fades in from R over 32 texels to 64 (a pixel's own R, packing.glsl: radius_share), since
# below that it blurs detail away: at 256² (54 views, R 11-163 texels) 9 taps everywhere cost 0.09-0.11 dB
# held-out, the fade nothing. Each method takes the widest that keeps its blur within a third of its AO pass
# (issue 12): blocked like the 5 taps, 7 cost 1.2-1.3x theirs and 9 1.5-1.7x (512², bunny front and
# cornell-box, interleaved): the hemisphere and hbao (blur / ao 0.19-0.23 with 5 taps) took 7 (9 since, below),
# gtao (0.12-0.16) took 9 and now takes 7 after a wide iteration (WIDE). Measured (four samples at 512² against a
# 4096-ray truth; grain, the RMS of the error's 9x9 high-pass where the truth is flat, in thousandths;
# cornell-box): the hemisphere 7.9 -> 6.5 (9 taps: 5.7), hbao 7.3 -> 5.2 (4.1), gtao 11.6 -> 5.9, PSNR within
# 0.06 dB. Pooled PSNR, training / held-out: 256² hemisphere 23.540 / 23.978 -> 23.547 / 23.979, hbao 23.548 /
# 23.116 -> 23.561 / 23.112, gtao 24.095 / 23.996 -> 24.120 / 24.003; 512² 23.405 / 23.877 -> 23.412 / 23.877,
# 23.430 / 23.028 -> 23.445 / 23.024, 23.933 / 23.800 -> 23.981 / 23.810. Measured again on a faster host
# (two sessions later, 512², 16 interleaved frames): 9 taps cost 1.16-1.25x the 7 taps' blur for the
# hemisphere and hbao, blur / ao 0.17-0.25 -> 0.20-0.29, within the third; hbao takes 9 now (NINE). The noise (one
# frame less the mean of 8 with the noise tile rolled, RMS in thousandths, cornell-box / stairs / still-life
# / crease): hbao 5.6 / 5.0 / 2.6 / 1.7 -> 4.2 / 4.6 / 2.2 / 1.4, the hemisphere 4.4 / 4.2 / 2.5 / 2.0 -> 3.2 /
# 3.6 / 1.9 / 1.5, PSNR -0.01 to -0.06 dB; pooled, training / held-out, hbao 23.828 / 23.429 -> 23.830 /
# 23.422 dB at 256² and 23.715 / 23.335 -> 23.718 / 23.324 at 512², the hemisphere 23.542 / 23.977 -> 23.544
# / 23.974 and 23.412 / 23.879 -> 23.415 / 23.871.
# The phases balanced (phase_balance): beside a crease the surface weights keep one face, so a pass's taps no
# longer hold the 4x4 tile's phases alike and the tile showed as dotted lines along the cornell-box sample's
# creases at 512²; each phase's weight is now capped at the median phase's (the same on a plane). On a crease of
# two planes, the tile's RMS in the crease's 8 columns 0.0071-0.0076 -> 0.0045-0.0049
# (tests/gl/test_denoise.py); the noise on the cornell-box (RMS, thousandths): gtao 4.7 -> 3.8, hbao 4.3 -> 4.0,
# the hemisphere (with 9 taps then) 3.2 -> 3.3; the samples' PSNR within 0.02 dB but gtao's crease (-0.09);
# pooled at 256², training / held-out, the hemisphere 23.544 / 23.974 -> 23.540 / 23.962 dB, hbao 23.830 /
# 23.422 -> 23.829 / 23.417, gtao 24.182 / 24.768 -> 24.183 / 24.764; the blur 1.01-1.08x (512², 12 interleaved
# frames). The cap is never below half the heaviest phase's (PHASE_FLOOR).
# The cap never below this part of the heaviest phase's weight: where a small object's edge keeps a few taps
# of some phases alone, a median of near-zero weights gave them the centre's say (the stability suite's depth
# clusters: the hemisphere at 100 units 0.0749 -> 0.0845 RMSE without the floor). blur.frag holds it as well.
PHASE_FLOOR = 0.5
SEVEN_TAPS = (2.0, 1.0, 1.0, 1.0)  # weights of |k| = 0 .. 3: 1, 1, 1, 2, 1, 1, 1
BLUR = dataclasses.replace(
    NARROW,
    kernel=SEVEN_TAPS,
    offsets=tuple(range(-3, 4)),
    narrow=NARROW.kernel,
    fade_texels=(packing.SUPER_TILE_FROM, packing.SUPER_TILE_FULL),  # the same 32 to 64 as ssrt's super-tile
    phase_balance=True,
)
# hbao's: the 9 taps (above). The hemisphere keeps the 7: its frame is what the default's budget is measured
# against (service/render/auto.py), and with 9 taps and the phases balanced it cost 1.13x in the chart's run
# (13.5 ms against 11.9), enough to let rtao's 32-ray entry at half resolution in as the default (1.31x).
NINE = dataclasses.replace(BLUR, name="nine", kernel=(1.0, 1.0, 1.0, 1.0, 0.5), offsets=tuple(range(-4, 5)))
# gtao's (its AO pass costs more, so its denoiser may too): where R spans many texels its noise is blotches
# larger than the blur (one slice a pixel, and the step jitter that differs from tile to tile: side walls
# near an occluder, dotted creases), which a wider kernel at step 1 does not reach. First one iteration of
# 5 taps 4 pixels apart (a 17-pixel footprint, on top of the 7 taps' 8-pixel box), fading in over the
# same 32 to 64 texels from no change; a straight-line fit's value at the centre, not the mean (the mean
# smeared the crease open: crease sample 35.0 -> 33.7 dB). Measured at 512² on the four samples against a
# 4096-ray truth, the noise as one frame less the mean of 8 with the noise tile shifted (RMS, thousandths;
# cornell-box / stairs / still-life / crease): 9 taps alone (before) 7.0 / 6.7 / 3.5 / 2.1, the worst
# 33-pixel window's blotch on the cornell-box 9.9 (ssrt's 5.7); this 4.8 / 6.6 / 3.2 / 1.8, 6.1; PSNR 21.27 /
# 31.07 / 26.85 / 35.00 -> 21.27 / 31.05 / 26.94 / 35.43 dB (9 taps then the wide iteration: 4.2 / 6.1 /
# 2.7 / 1.6, 5.7, but 21.25 / 30.94 / 26.92 / 35.24 dB; gtao at 32 samples, 2x its AO pass: 4.9 on the
# cornell-box, its blotch 9.7). Pooled PSNR, training / held-out: 256² 24.173 / 24.779 -> 24.158 / 24.787
# dB, 512² 24.049 / 24.585 -> 24.044 / 24.592; ridge 0.1 against 0.2, 0.4 and 1.0 on the samples: the best
# PSNR for about the same noise. Cost (512², 8 interleaved frames): blur 10.4 -> 20.0 ms on the cornell-box,
# 8.6 -> 16.8 on the bunny's front view, blur / ao 0.17-0.20 -> 0.33-0.38 (0.24-0.28 on a faster host later),
# about the third issue 12 allows; the hemisphere and hbao would go to 0.37-0.67 for as much less noise (hbao
# 6.1 -> 3.4, the hemisphere 4.9 -> 2.5 on the cornell-box); hbao takes the 9 taps instead (NINE, above).
WIDE = dataclasses.replace(
    BLUR,
    name="wide",
    wide_steps=(4,),
    wide_kernel=(1.0, 1.0, 0.5),
    wide_ridge=0.1,
    wide_fade=(packing.SUPER_TILE_FROM, packing.SUPER_TILE_FULL),
)
ATROUS = Filter(
    "atrous",
    kernel=(3 / 8, 1 / 4, 1 / 16),
    steps=(1, 2, 4),
    plane=0.05,
    normal_squarings=5,
    depth_steps=1.0,
    extent=0.3,
    extent_per_sample=True,
    # Its step-1 pass measures the extent across the view ray alone, and its step-2 pass keeps half the distance along
    # the ray where all its taps lie on the centre's surface (along_shares; blur.frag: u_extent_along,
    # u_extent_along_even). On a surface seen at a slant neighbouring pixels lie far apart along the ray: the 3-D
    # distance gave a row's neighbours little weight, a column's their full one, and the noise streaked down the wall
    # (the cornell-box sample at 512², 8 rays, the side walls' noise: one frame less the mean of 8 seeds; its
    # correlation over 2 and 4 columns 0.45, 0.19 -> 0.57, 0.24 with the first pass across the ray -> 0.65, 0.34 with
    # the second's, against 0.91, 0.76 over as many rows, unchanged; RMS 9.96 -> 9.20 -> 8.58 thousandths). Across the
    # ray a pixel's neighbours stay within the extent, so the pass blurs along the surface both ways, as the plane and
    # normal weights let it. Pooled PSNR (bench views, training / held-out), the 3-D distance everywhere -> the first
    # pass across the ray -> with the second's: 256², 4 rays 38.09 / 37.26 -> 38.36 / 37.64 -> 38.40 / 37.68 dB, 8 rays
    # 40.01 / 39.27 -> 40.37 / 39.87 -> 40.40 / 39.93, 16 rays 41.82 / 41.18 -> 42.22 / 41.96 -> 42.23 / 42.02, 32 rays
    # 43.62 / 43.16 -> 43.92 / 43.86 -> 43.90 / 43.90; 512², 8 rays 41.83 / 42.14 -> 41.88 / 42.28 -> 41.86 / 42.30; the
    # four samples at 512² +0.03 to +0.23 dB, then +0.03 to +0.10. The second pass's share without the surface test
    # opened concave creases: rtao at 4 rays within 2 pixels of one (tests/gl/test_accuracy.py: CREASE_BIAS) +0.0127 ->
    # +0.0192 on crease/front, +0.0127 with it. Also measured: no extent at all in the first pass (32 rays 43.67 /
    # 44.22: training lower); the first pass's own share behind the same surface test (the crease bias back to 0.0109,
    # but held-out at 8 rays 39.77 dB, 4 rays 37.54); the second pass wholly across the ray (8 rays 39.80 / 42.22 held-
    # out at 256² / 512²); the third's (step 4) share lowered too, to 0.7 (noise 8.02, the crease sample 50.69 -> 50.23
    # dB), or behind the surface test at 0.5 (noise 7.98, the cornell-box sample -0.3 dB): the widest step smears AO
    # along a receding surface; symmetric pairs (taps +-k weigh the less of the two, as ssrt's wide iteration: the
    # crease bias 0.000, but the noise 10.7 and held-out -0.8 dB); at half resolution, the first pass across the ray (16
    # rays 38.32 / 38.14 -> 38.27 / 38.02 dB: its wider half extent already reaches the neighbours) or the second's
    # share behind the surface test (38.27 / 38.06): not there.
    along_shares=((1, 0.0, 0.0), (2, 1.0, 0.5)),
    # At half resolution a texel spans two pixels, so two iterations (13 texels, 26 pixels) nearly cover the
    # full frame's 29-pixel footprint, and the extent, not the spacing, bounds it in the world. Measured on the
    # bench views at 256² (54; training / held-out pooled PSNR, blur ms median): 8 rays 35.69 / 34.95 dB,
    # 8.4 ms -> 36.08 / 35.55 dB, 4.7 ms; 4 rays 34.10 / 33.02 -> 34.37 / 33.54; 16 rays 37.09 / 36.74 ->
    # 37.43 / 37.28; 32 rays 38.14 / 38.29 -> 38.42 / 38.67. Extent 0.4 / 0.5 / 0.6 at 8 rays: training
    # 35.98 / 36.08 / 36.04 dB; the third iteration kept at extent 0.4: 36.01, 7.2 ms. At full resolution
    # the same schedule lost training PSNR (39.62 -> 39.50 dB; with extent 0.4, -0.07 to -0.4 dB at 4-32 rays
    # and -0.22 at 512²) and stays as it was. At 512² (AO at 256²; 8 rays) half resolution's schedule is
    # about even: 38.48 / 38.23 -> 38.30 / 38.31 dB (extent 0.4: 38.35 / 38.39); its blur there 14.2 -> 8.9 ms
    # (stanford-bunny/front, 15 frames each in turn). Retuned once the upsample kept to the tangent plane
    # and the passes fitted a slope (below; training / held-out at 256² at half resolution, 16 rays): extent
    # 0.4 / 0.5 / 0.6 / 0.7 / 0.8 38.04 / 38.23 / 38.29 / 38.27 / 38.21 dB training; 0.7 with the ridge
    # for the rays (below) 38.23 / 37.94 -> 38.32 / 38.14, 4 rays 34.77 / 34.03 -> 34.88 / 34.14, 8 rays
    # 36.68 / 36.16 -> 36.79 / 36.33, 32 rays 39.32 / 39.33 -> 39.36 / 39.51.
    half_steps=(1, 2),
    half_extent=0.7,
    # At a concave crease AO is least and rises away from it along each face, while the surface weights keep
    # the centre's face alone: the taps lie on one side and their weighted mean came out open, by +0.012 to
    # +0.030 at the crease's pixels, fading over 4 pixels (the four samples at 512², 8 rays, against a
    # 4096-ray truth; the raw AO is unbiased there). A straight-line fit of AO against the tap's offset,
    # taken at the centre, follows the slope instead; the ridge (in taps², added to the offsets' variance)
    # keeps the fitted slope from amplifying the noise where the taps crowd the centre. Tuned on the training
    # views (256², pooled PSNR, training / held-out): at 16 rays at half resolution the mean 37.43 / 37.27
    # dB, ridge 0.02 37.60 / 37.60, 0.05 37.62 / 37.62, 0.1 37.63 / 37.62, 0.2 37.62 / 37.58, 0.5 37.57 /
    # 37.49; at 8 rays 39.63 / 38.90 -> 0.1 39.98 / 39.24, 0.2 40.01 / 39.28; at 4 rays 37.78 / 36.85 ->
    # 0.2 38.09 / 37.26 (0.02 loses: 37.59 / 36.73); at 8 rays at half resolution 0.2 is best too. The
    # fewer the rays, the larger the best ridge, so it shrinks as rays^-1/2 as the noise does: 0.4 for one
    # ray, 0.2 at 4, 0.1 at 16 (with the tighter upsample and the wider half extent, at half resolution:
    # 4 rays best at 0.2, 8 at 0.1-0.14, 16 and 32 at 0.05-0.1; one ray's 0.3 / 0.4 / 0.5 within 0.03 dB on
    # training at 4-32 rays and both resolutions). The bias within 2 pixels of a crease falls by 39-46%
    # (tests/gl/test_accuracy.py: CREASE_BIAS). It costs nothing measurable: three more sums a tap in
    # fetch-bound passes (512², 15 interleaved frames, blur ms 0.95-1.02x at half resolution, 0.96-1.12x at
    # full, the host's noise). Re-tuned once rtao's rays took the screen pattern (ray_pattern.screen_randoms;
    # training at 4 / 8 / 16 rays): extent 0.25 39.29 / 41.15 / 42.57 dB, 0.3 39.33 / 41.23 / 42.74, 0.35 39.27 /
    # 41.15 / 42.69; half extent (8 / 16 rays) 0.55 37.29 / 38.58, 0.7 37.29 / 38.58, 0.85 37.21 / 38.49: they stay.
    slope_ridge=0.4,
)
# ssrt's blur: its step jitter and rotation follow the 8x8 super-tile where R spans 32 texels or more
# (shaders/packing.glsl: super_tile_share, tile_phase, with what it buys and costs), and its 3 rays a pixel
# (medium then; 4 since) left blotches larger than an 8x8 box there (still-life's floor by the wall, the
# cornell-box's back wall). So, as gtao's, a wide iteration before the 5 taps: 5 taps 4 pixels apart (1/2, 1, 1,
# 1, 1/2) fading in over the same 32 to 64 texels. Separable over x and y it weighs the super-tile's four phases
# alike on a plane (a quarter each), which a super-tile pass of 4 diagonal taps at (+-2, +-2) did before it. Its
# taps +-k weigh the less of their two weights (symmetric): beside a crease the surface keeps one side alone and
# the pair goes, where the weighted mean came out open and gtao's straight-line fit (ridge 0.1) extrapolated the
# concave profile open too (cornell-box 512², after the super-tile pass: 36.48 -> 35.60 dB with the fit, 36.10
# with the pairs). Measured, ssrt/medium, against the super-tile pass and 5 taps: the four samples at 512²
# cornell-box / stairs / still-life / crease 36.48 / 37.82 / 40.58 / 43.63 -> 37.20 / 38.71 / 41.19 / 43.93 dB;
# pooled PSNR, training / held-out, 34.70 / 35.26 -> 34.93 / 35.39 dB at 256², 35.47 / 34.19 -> 35.93 / 34.46 at
# 512² (3 taps, 1/2, 1, 1/2: 35.83 / 34.46, but blotches 6.29); the cornell-box's noise
# (tests/gl/test_jitter.py: _noise_of; RMS / blotches) 6.49 / 6.32 -> 5.79 / 5.82, its back wall's bands 5.25 /
# 4.06 -> 3.39 / 1.92; the blur 1.46x (512², TIMING_VIEWS, 3 interleaved rounds: 12.3 -> 18.0 ms). Also
# measured: the super-tile pass kept before 3 such taps (1/2, 1, 1/2): 36.64 / 38.74 / 41.09 / 44.41 dB, 34.90 /
# 35.35, noise 5.50 / 5.17, but its blur 2.0x; its pairs symmetric too: blotches 9.86 (where a pair goes, its
# phases no longer balance); 7 or 9 taps at step 1 (the blur's own fade) left blotches 5.96 and 5.45 for 36.42
# and 36.06 dB on the cornell-box; the 5 taps' own pairs symmetric (the 4x4 tile no longer cancelled beside
# creases): pooled 33.90 / 33.88 dB.
TILED = dataclasses.replace(
    NARROW,
    name="tiled",
    wide_steps=(4,),
    wide_kernel=(1.0, 1.0, 0.5),
    wide_fade=(packing.SUPER_TILE_FROM, packing.SUPER_TILE_FULL),
    wide_symmetric=True,
)
FILTERS: dict[str, Filter] = {f.name: f for f in (BLUR, NINE, WIDE, ATROUS, TILED)}
