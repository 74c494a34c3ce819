"""The step jitter of the hemisphere, hbao and gtao (service/render/methods.py: step_jitter, noise_tile): the
tile's properties, and what it is for, no streaks on the cornell-box sample's grazing side walls; and the
blur's wide kernels there (service/render/filters.py: BLUR, WIDE), less grain, and gtao's wide iteration,
fewer blotches."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.ndimage import binary_erosion, uniform_filter, uniform_filter1d

from bench import reference_cache
from bench.harness import ao_of
from bench.samples import sample_job
from service.render import denoise, methods, packing
from service.scene.samples import get_sample


def test_the_jitter_tile_spreads_every_4x4_block_and_never_repeats_one() -> None:
    tile = methods.noise_tile()
    assert tile.shape == (methods.JITTER_TILE, methods.JITTER_TILE, 4)
    glsl = (Path(__file__).parents[2] / "shaders" / "packing.glsl").read_text()
    assert f"const int JITTER_TILE = {methods.JITTER_TILE};" in glsl  # the shaders wrap at the same size
    # the rotations stay the 4x4 tile the blur's 4-wide box cancels (and the twins read)
    assert np.array_equal(tile[..., :2], np.tile(methods.noise_texture(), (16, 16, 1)))
    j = methods.step_jitter()
    assert j.min() >= 0 and j.max() < 1
    blocks = j.reshape(16, 4, 16, 4).transpose(0, 2, 1, 3).reshape(-1, 16)
    # an aligned 4x4 block is a lattice of 1/16, shifted: its largest gap is 1/16 of the unit interval (16
    # uniform random values: 0.25 on average)
    s = np.sort(blocks, axis=1)
    gaps = np.diff(np.concatenate([s, s[:, :1] + 1], axis=1), axis=1).max(axis=1)
    assert gaps.max() < 1 / 16 + 1e-9, gaps.max()
    # paired with the block's rotations as Hammersley's set: the rotation of rank r takes the stratum of r's
    # bits reversed (counted from rank 0's), so each quarter of the rotations meets each quarter of the jitters
    ranks = methods.rotation_ranks().ravel()
    assert sorted(ranks) == list(range(16))
    reversed_bits = np.array([int(f"{r:04b}"[::-1], 2) for r in ranks])
    for b in blocks:
        stratum = np.round(np.mod(b - b[ranks == 0], 1.0) * 16).astype(int) % 16
        assert np.array_equal(stratum, reversed_bits)
    # and no two blocks hold the same jitters: a 4x4 tile of jitter marched every rotation with one ladder
    assert len({tuple(np.round(b, 6)) for b in blocks}) == len(blocks)
    # in each 8x8 super-tile the four pixels of a rotation (4 apart) hold four stratified jitters, u + k/4
    n = methods.SUPER_TILE
    copies = j.reshape(64 // n, 2, n // 2, 64 // n, 2, n // 2).transpose(0, 3, 2, 5, 1, 4).reshape(-1, 4)
    strata = np.sort(np.floor(np.mod(copies - copies[:, :1], 1.0) * 4 + 1e-9), axis=1)
    assert np.array_equal(strata, np.tile(np.arange(4.0), (len(copies), 1)))
    assert np.array_equal(tile[..., 2], np.clip(np.floor(j * 255 + 0.5), 0, 255).astype(np.uint8))


def _side_walls(pipeline, method: str) -> tuple[np.ndarray, list[np.ndarray]]:
    """The error's horizontal high-pass on the cornell-box sample at 512² against a 256-ray reference, and the
    side walls (normals along +-x) where its 9-pixel window lies on the wall."""
    s = get_sample("cornell-box")
    job = sample_job("cornell-box", 512, method)
    ref = reference_cache.reference(s.geometry, job.camera, s.radius, 256)["ao"]
    res = pipeline.render(job)
    err = ao_of(res) - ref
    high = err - uniform_filter1d(err, 9, axis=1)
    normal_x = packing.unpack_normal(res.gbuffer)[..., 0]
    mask = packing.unpack_mask(res.gbuffer)
    walls = []
    for wall in (mask & (normal_x > 0.9), mask & (normal_x < -0.9)):
        walls.append(wall & np.roll(wall, 4, axis=1) & np.roll(wall, -4, axis=1))
    return high, walls


# The coherence along y (8 rows) of that high-pass, mean of the two walls, after the 5-tap blur (what the
# jitter was measured with: the wider kernel's fade leaves mostly the walls' vertical bias, so coherence
# rises as the grain falls, and the test below holds the amplitudes). Streaks make it high; grain, low.
# Measured with this tile / before it (hbao and gtao jittered by a 4x4 Bayer value, the hemisphere's kernel
# lengths the same in every pixel): hemisphere 0.54 / 0.77, hbao 0.41 / 0.65, gtao 0.23 / 0.67.
STREAK_BOUND = {"hemisphere": 0.62, "hbao": 0.52, "gtao": 0.45}


@pytest.mark.parametrize("method", sorted(STREAK_BOUND))
def test_no_streaks_on_the_cornell_box_side_walls(pipeline, method: str, monkeypatch) -> None:
    for name in ("blur", "nine", "wide"):
        monkeypatch.setitem(denoise.FILTERS, name, denoise.NARROW)
    high, walls = _side_walls(pipeline, method)
    lag = 8
    corr = []
    for near in walls:
        both = near[:-lag] & near[lag:]
        assert both.sum() > 5000
        corr.append(np.corrcoef(high[:-lag][both], high[lag:][both])[0, 1])
    assert np.mean(corr) < STREAK_BOUND[method], corr


# The blur as shipped (its kernel fades to 7 taps, hbao's to 9, gtao's to 7 after its wide iteration, where R spans 32
# texels and more: R 61-97 here), in thousandths, mean of the two walls: the grain, the RMS of the high-pass
# (the 256-ray reference's own is about 5 of it), and the streaks, the RMS of its mean over 16 rows.
# Measured, 5 taps / the wide kernels then (7 taps, gtao's 9) / as shipped (and the stratified jitter, the
# phases balanced): grain hemisphere 8.44 / 7.66 / 7.74, hbao 8.29 / 7.21 / 6.82, gtao 12.08 / 7.56 / 6.70;
# streaks 6.69 / 6.37 / 6.44, 6.09 / 5.63 / 5.55, 7.99 / 6.05 / 5.49. The hemisphere's range check since counts
# half an edge-on occluder's depth offset (shaders/ao_hemisphere.frag: EDGE_DEPTH_SHARE): the tall box's side
# face, a sliver seen edge-on, now darkens the left wall beside it, more than the truth (docs/samples.md), and
# its grain and streaks there went 7.74 -> 7.89 and 6.44 -> 6.58 (the sample's PSNR 18.7 -> 19.9 dB). With the
# block's jitter paired with its rotations as Hammersley's set (methods.step_jitter) the hemisphere's went to
# 7.80 and 6.49, hbao's 6.79, 5.48 -> 6.85, 5.56 and gtao's 6.90, 5.73 -> 7.02, 5.87 (its streak coherence above
# 0.263 -> 0.214: what rose is the walls' lumps, not lines).
GRAIN_BOUND = {"hemisphere": 8.0, "hbao": 7.2, "gtao": 7.3}
STREAKS_BOUND = {"hemisphere": 6.7, "hbao": 5.8, "gtao": 6.1}


@pytest.mark.parametrize("method", sorted(GRAIN_BOUND))
def test_the_side_walls_show_little_grain_and_no_streaks(pipeline, method: str) -> None:
    high, walls = _side_walls(pipeline, method)
    grain, streaks = [], []
    along_y = uniform_filter1d(high, 16, axis=0)
    for near in walls:
        inner = near & np.roll(near, 8, axis=0) & np.roll(near, -8, axis=0)  # the 16 rows' window on the wall
        assert inner.sum() > 5000
        grain.append(1000 * np.sqrt(np.mean(high[inner] ** 2)))
        streaks.append(1000 * np.sqrt(np.mean(along_y[inner] ** 2)))
    assert np.mean(grain) < GRAIN_BOUND[method], grain
    assert np.mean(streaks) < STREAKS_BOUND[method], streaks


def _noise_of(pipeline, method: str, shifts: int = 8) -> tuple[float, float]:
    """What of a method's AO on the cornell-box sample at 512² is its noise pattern's: one frame less the mean
    of ``shifts`` frames with the noise tile rolled (the rotations and the step jitter together; ssrt's
    jitter follows the pixel, packing.glsl's tile_jitter, so for ssrt the rotations alone), in
    thousandths over the surface 16 pixels in from its edges: the RMS, and the worst 33-pixel window's RMS of
    the noise's 9-33 pixel band (blotches)."""
    # (params: the method's own; a variant a test registers has no program checked at start-up to look them up in)
    job = dataclasses.replace(sample_job("cornell-box", 512, method), params={})
    tile = methods.noise_tile()
    rng = np.random.default_rng(7)
    frames = []
    try:
        for k in range(shifts):
            dy, dx = (0, 0) if k == 0 else rng.integers(0, methods.JITTER_TILE, 2)
            with pipeline.ctx:
                pipeline._noise.write(np.ascontiguousarray(np.roll(tile, (dy, dx), (0, 1))).tobytes())
            res = pipeline.render(job)
            frames.append(ao_of(res))
    finally:
        with pipeline.ctx:
            pipeline._noise.write(tile.tobytes())
    surface = packing.unpack_mask(res.gbuffer)
    inner = binary_erosion(surface, iterations=16)
    noise = np.where(surface, frames[0] - np.mean(frames, axis=0), 0.0)
    band = uniform_filter(noise, 9) - uniform_filter(noise, 33)
    share = np.maximum(uniform_filter(inner * 1.0, 33), 1e-9)
    local = np.sqrt(np.maximum(uniform_filter(np.where(inner, band**2, 0.0), 33), 0.0) / share)
    windows = binary_erosion(inner, iterations=16)
    return 1000 * float(np.sqrt(np.mean(noise[inner] ** 2))), 1000 * float(np.percentile(local[windows], 99))


# The noise on the cornell-box sample (R 61-97 texels): gtao's one slice a pixel and a jitter that differs
# from tile to tile left blotches on the side walls and dotted creases, which the wide iteration before its
# blur (denoise.WIDE) takes out; the jitter stratified in 8x8 super-tiles (methods.step_jitter) takes some
# more from the others. Measured (RMS, the worst window's blotches): gtao with its 9 taps alone 6.7, 9.3, with
# the wide iteration 5.0, 5.4, the stratified jitter 4.7, 5.0 and the phases balanced (as shipped) 3.8, 4.9;
# hbao 6.0, 6.7 -> 5.7, 6.0 (the jitter) -> 4.3, 5.4 (9 taps, not 7) -> 4.0, 5.4; the hemisphere (7 taps)
# 4.8, 5.1 -> 4.4, 3.7 -> 4.4, 3.8; ssrt (its own super-tile) 6.5, 6.3, with its wide iteration in place of
# the super-tile pass (denoise.TILED) 5.8, 5.8, at 4 rays (its medium preset since, 3 before) 4.3, 4.7, the
# sample's walls joined at its edges (service/scene/samples.py) 4.2, 4.5. hbao and gtao since weigh what a
# pixel adds over its directions' expected weight (shaders/ao_hbao.frag, ao_gtao.frag; a preset changes the
# noise, not the answer: tests/gl/test_accuracy.py): gtao 3.8, 4.9 -> 4.2, 6.1, hbao 4.0, 5.4 -> 4.4, 6.4; the
# pattern that no longer differs from its 256-sample image (9-33 px band: gtao 9.9 -> 3.5, hbao 8.1 -> 3.2)
# and, against the truth in that band, gtao's error fell on all four samples. hbao since guesses the solid behind
# an occluder beyond R (shaders/ao_hbao.frag: raise_behind): the side walls beside the boxes now hold their
# shadow, which it missed (the sample 20.8 -> 22.1 dB), and its noise with it: 4.0, 7.0 -> 4.2, 8.1; gtao, which
# guesses it too, 4.2, 6.1 -> 4.2, 5.8. Both since draw their slices from the density of |n_p| (packing.glsl:
# slice_angle; test below): hbao 4.2, 8.2 -> 3.9, 5.9, gtao 4.2, 5.8 -> 3.7, 4.7; and the jitter of a block is
# paired with its rotations as Hammersley's set (methods.step_jitter): hbao 3.9, 5.9 -> 3.6, 5.3, gtao 3.7, 4.7
# -> 3.7, 4.6, the hemisphere 4.5, 3.8 -> 4.0, 3.3.
MOTTLE_BOUND = {"gtao": (4.3, 5.3), "ssrt": (5.0, 5.4), "hbao": (4.1, 6.0), "hemisphere": (4.6, 3.8)}


@pytest.mark.parametrize("method", sorted(MOTTLE_BOUND))
def test_little_mottle_is_left_on_the_cornell_box(pipeline, method: str) -> None:
    rms, blotch = _noise_of(pipeline, method)
    assert rms < MOTTLE_BOUND[method][0] and blotch < MOTTLE_BOUND[method][1], (rms, blotch)


# (RMS, blotch) drawn by weight / evenly, at most: measured hbao 0.84, 0.74, gtao 0.89, 0.90 (with the
# Hammersley-paired jitter; before it 0.94, 0.73 and 0.89, 0.81)
DRAWN_BOUND = {"hbao": (0.9, 0.8), "gtao": (0.94, 0.95)}


@pytest.mark.parametrize("method", sorted(DRAWN_BOUND))
def test_slices_drawn_by_their_weight_leave_fewer_blotches(pipeline, method: str, monkeypatch) -> None:
    """hbao's direction pairs and gtao's slices weigh |n_p|, which on the cornell-box sample's side walls (seen
    at a slant) runs from near 0 to 1 over the half turn; drawn evenly, one pair or slice a pixel, the weight
    changed with the tile's rotation. Drawn from its density (packing.glsl: slice_angle), a slice weighs about
    1: the same answer, less noise. Measured against evenly drawn (IMPORTANCE 0; RMS, the worst window's
    blotch, thousandths): hbao 4.33, 7.10 -> 3.64, 5.25; gtao 4.17, 5.11 -> 3.73, 4.60; the sample's mean AO
    within 0.001 of it."""
    even = dataclasses.replace(
        methods.METHODS[method],
        name=f"{method}-even-slices",
        defines=(*methods.METHODS[method].defines, ("IMPORTANCE", 0)),
    )
    monkeypatch.setitem(methods.METHODS, even.name, even)
    rms, blotch = _noise_of(pipeline, method)
    rms_even, blotch_even = _noise_of(pipeline, even.name)
    most_rms, most_blotch = DRAWN_BOUND[method]
    assert rms < most_rms * rms_even and blotch < most_blotch * blotch_even, (rms, blotch, rms_even, blotch_even)
    drawn, evenly = (
        pipeline.render(dataclasses.replace(sample_job("cornell-box", 512, m), params={})) for m in (method, even.name)
    )
    surface = packing.unpack_mask(drawn.gbuffer)
    assert abs(ao_of(drawn)[surface].mean() - ao_of(evenly)[surface].mean()) < 0.002
