"""ssrt's march (shaders/ao_ssrt.frag): its rays' elevations spread over their strata (methods.radial_shift),
so that the denoised AO is the whole cosine integral and not a quadrature of a few fixed elevations; and the
point halfway back from the first one found past a solid, so that a step longer than a wall is thick does
not jump it."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import uniform_filter1d

from bench import reference_cache
from bench.harness import ao_of, eval_mask, job_for, metrics
from bench.samples import sample_job
from bench.scenes import bench_views
from service.render import methods, packing
from service.scene.samples import get_sample


def test_the_tile_rays_form_one_stratified_set_in_azimuth_and_elevation() -> None:
    """Each pixel of the 4x4 tile takes rotation index k (an angle k/16 of a turn) and radial shift
    (bitreverse(k) + 0.5) / 16: the 16 pairs are a Hammersley set, so that together the tile's rays fill
    every stratum of azimuth and of elevation once."""
    order, _ = methods._rotation_order(4, 1234)
    shift = methods.radial_shift()
    angles = np.arctan2(*(methods.noise_texture().reshape(-1, 2).astype(float) / 255 * 2 - 1).T[::-1])
    k = np.round((angles - angles[order == 0]) / (2 * np.pi) * 16) % 16
    assert np.array_equal(k, order)  # the rotation index is the angle's
    strata = np.floor(shift.reshape(-1) * 16).astype(int)
    assert sorted(strata) == list(range(16))  # one pixel a stratum of elevation
    rev = [int(format(int(i), "04b")[::-1], 2) for i in order]
    assert np.array_equal(strata, rev)  # paired with the rotation by the radical inverse
    # 3 rays (24 samples): u = (i + shift) / 3 takes 48 distinct values, one in each 1/48
    u = (np.arange(3)[:, None] + shift.reshape(1, -1)) / 3
    assert sorted(np.floor(u.reshape(-1) * 48).astype(int)) == list(range(48))
    # and the texture the shader reads holds it in A, tiled with the rotations
    tile = methods.noise_tile()
    assert np.array_equal(tile[..., 3], np.tile(np.floor(shift * 255 + 0.5).astype(np.uint8), (16, 16)))


def _back_wall_bands(pipeline) -> float:
    """Thousandths: the RMS over the cornell-box sample's back wall at 512² of the error's horizontal high-pass
    (17 pixels) averaged over 16 rows, against a 256-ray reference: bands parallel to the side walls."""
    s = get_sample("cornell-box")
    job = sample_job("cornell-box", 512, "ssrt")
    ref = reference_cache.reference(s.geometry, job.camera, s.radius, 256)["ao"]
    res = pipeline.render(job)
    err = ao_of(res) - ref
    wall = packing.unpack_mask(res.gbuffer) & (packing.unpack_normal(res.gbuffer)[..., 2] > 0.9)
    along = uniform_filter1d(err - uniform_filter1d(err, 17, axis=1), 16, axis=0)
    inner = wall.copy()
    for d in range(-8, 9, 4):
        inner &= np.roll(wall, d, axis=0) & np.roll(wall, d, axis=1)
    assert inner.sum() > 20000
    return 1000 * float(np.sqrt(np.mean(along[inner] ** 2)))


def test_no_bands_along_the_cornell_box_back_wall(pipeline) -> None:
    # measured 3.9; with every pixel's rays at the strata's centres (the parameters as now) 5.6
    assert _back_wall_bands(pipeline) < 4.4


def test_the_room_corner_walls_are_not_stepped_over(pipeline) -> None:
    """room-corner-wide (10 cm walls and floor, R 1.05: steps of about R / 8 are longer than a wall is thick)
    at 256² against a 256-ray reference: measured 39.3 dB, bias -0.0000; without the point halfway back (the
    parameters as now) 32.7 dB."""
    (bv,) = bench_views(names=["room-corner-wide/corner"])
    job = job_for(bv, 256, "ssrt")
    ref = reference_cache.reference(bv.scene.geometry, job.camera, bv.scene.radius, 256)
    res = pipeline.render(job)
    m = metrics(ao_of(res), ref["ao"], eval_mask(res.gbuffer, ref, job.camera))
    assert m["psnr"] > 38.5 and abs(m["bias"]) < 0.002, m
