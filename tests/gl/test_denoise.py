"""The surface-aware denoiser (shaders/blur.frag) against its NumPy twin (service/render/denoise.py), and
the properties it was built for: no streaks on slanted walls (the relative-depth blur it replaced averaged
along one axis there), the 4x4 rotation noise removed exactly on a plane, convex edges kept."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from bench.harness import ao_of
from bench.samples import sample_job
from service.render import denoise, packing
from service.render.job import MeshData, RenderJob
from service.render.methods import METHODS
from service.scene.mesh import geometry_from_arrays
from service.scene.samples import box, combine, sphere
from tests.conftest import ao_float, make_camera


def _scene():
    parts = [box((6, 0.1, 6), (0, -0.05, 0)), box((6, 3, 0.1), (0, 1.5, -2.05)), box((0.8, 0.8, 0.8), (0.3, 0.4, -1.2))]
    parts.append(sphere(0.35, (-0.7, 0.35, -0.9)))
    return combine(parts, "denoise-twin")


def _room_job(
    method: str, size: tuple[int, int], blur: bool, normal_encoding: str = "camera", radius: float = 0.5
) -> RenderJob:
    """The scene seen into its corner (4 rays for rtao, 16 samples otherwise, R 0.5), AO only."""
    g = _scene()
    camera = make_camera(g, eye=(1.6, 1.1, 1.4), target=(-0.2, 0.4, -1.5), fov=70.0, width=size[0], height=size[1])
    mesh = MeshData(g.mesh_id, g.vertices, g.normals, g.faces)
    samples = 4 if method == "rtao" else 16
    return RenderJob(
        g.mesh_id, camera, method, samples, radius, blur, ("ao",), mesh=mesh, normal_encoding=normal_encoding
    )


# (45, 31): odd, the blocked passes' last column and row (rtao's a-trous, a pixel a fragment, hardly
# changes so small an image). R 2 and 5: R spans 30-70 texels, where ssrt's super-tile
# pass fades in (share 0.25-0.9); at R 0.5 its share is 0.
@pytest.mark.parametrize(
    ("method", "size", "radius"),
    [
        ("hemisphere", (96, 80), 0.5),
        ("gtao", (96, 80), 0.5),
        ("rtao", (96, 80), 0.5),
        ("hemisphere", (45, 31), 0.5),
        ("gtao", (45, 31), 0.5),
        ("ssrt", (96, 80), 2.0),
        ("ssrt", (45, 31), 5.0),
        ("hemisphere", (96, 80), 2.0),
        ("hbao", (45, 31), 5.0),
        ("gtao", (96, 80), 2.0),
    ],
)
@pytest.mark.parametrize("encoding", ["camera", "view"])
def test_gl_denoiser_matches_its_numpy_twin(
    pipeline, method: str, encoding: str, size: tuple[int, int], radius: float
) -> None:
    """rtao's a-trous runs a pixel a fragment, the screen-space blur blocked (gl_passes.blocked), ssrt's after
    its wide iteration: all the twin's maths."""
    job = _room_job(method, size, blur=False, normal_encoding=encoding, radius=radius)
    camera = job.camera
    raw = pipeline.render(job)
    out = pipeline.render(dataclasses.replace(job, blur=True))
    f = denoise.FILTERS[METHODS[method].denoiser]
    if radius > 1:  # where ssrt's super-tile and the wide blur's kernel fade in (both from 32 to 64 texels)
        pos = packing.reconstruct_positions(raw.gbuffer, camera.far, camera.scale, camera.offset)
        share = packing.super_tile_share(pos, camera.scale, size, radius)[packing.unpack_mask(raw.gbuffer)]
        assert 0.1 < share.mean() < 0.95 and share.max() > 0.5, (share.mean(), share.max())
        assert (packing.SUPER_TILE_FROM, packing.SUPER_TILE_FULL) in (f.fade_texels, f.wide_fade)
    twin = denoise.denoise(
        ao_float(raw), raw.gbuffer, camera.far, camera.scale, camera.offset, f, job.radius, job.samples, encoding
    )
    d = np.abs(twin * 255 - out.ao.astype(np.float64))
    # measured: at most one 8-bit code apart (float rounding on either side of a code boundary); 78-89% equal
    # for ssrt's noisier AO through three passes, 90-99% otherwise
    equal = 0.75 if method == "ssrt" else 0.9
    assert d.max() <= 1.0 + 1e-6 and (d < 0.5).mean() > equal, (d.max(), (d < 0.5).mean())
    # and the filter did something: the raw AO differs on the surface
    surface = packing.unpack_mask(raw.gbuffer)
    assert np.abs(ao_float(raw) - ao_float(out))[surface].mean() > 0.005


@pytest.mark.parametrize("method", ["hemisphere", "rtao"])
def test_float_ao_goes_through_the_same_blur(pipeline, method: str) -> None:
    """Float AO (RGBA32F guided texels; the hemisphere's blocked passes, rtao's a pixel a fragment) is the
    8-bit AO before its rounding: within half a code, at an odd size (the blocks' last column and row)."""
    job = _room_job(method, (45, 31), blur=True)
    eight = pipeline.render(job).ao
    floats = pipeline.render(dataclasses.replace(job, formats={"ao": "float32"})).ao
    assert eight is not None and floats is not None and floats.dtype == np.float32
    assert floats.shape == eight.shape == (31, 45)
    # measured at most: 0.498 of a code (hemisphere), 0.502 (rtao: the 8-bit job rounds to 16 bits between
    # six passes, the float one keeps float32)
    assert np.abs(floats * 255 - eight).max() <= 0.51


def _plane_gbuffer(tilt_deg: float, size: int = 64) -> tuple[np.ndarray, float, tuple, tuple]:
    """A packed G-buffer of a plane through (0, 0, -3) whose normal is tilted ``tilt_deg`` from the view
    axis about the camera's y axis: a wall seen at a grazing angle for large tilts."""
    far = 10.0
    scale, offset = (1.0, 1.0), (0.0, 0.0)
    rays = packing.view_rays(size, size, scale, offset)
    t = np.radians(tilt_deg)
    n = np.array([np.sin(t), 0.0, np.cos(t)])
    p0 = np.array([0.0, 0.0, -3.0])
    depth_t = (p0 @ n) / (rays @ n)  # ray parameter: point = rays * t, depth = t (rays have z = -1)
    g = packing.pack(np.broadcast_to(n, (size, size, 3)), depth_t, far)
    return g, far, scale, offset


def _axis_weights(f: denoise.Filter, gbuf, far, scale, offset, radius: float) -> dict[str, float]:
    """Sum of the non-centre tap weights (relative to the kernel's) at the image centre along x and y."""
    pos = packing.reconstruct_positions(gbuf, far, scale, offset)
    nrm = packing.unpack_normal(gbuf)
    c = pos.shape[0] // 2
    out = {}
    for axis, (dr, dc) in {"x": (0, 1), "y": (1, 0)}.items():
        got = want = 0.0
        for k in (-2, -1, 1, 2):
            q = (c + k * dr, c + k * dc)
            got += float(
                denoise.tap_weight(
                    pos[c, c], nrm[c, c], pos[q], nrm[q], f.kernel[abs(k)], radius, f.plane, f.normal_power, 0.0
                )
            )
            want += f.kernel[abs(k)]
        out[axis] = got / want
    return out


@pytest.mark.parametrize("tilt", [0.0, 60.0, 80.0])
def test_a_slanted_wall_is_blurred_along_both_axes(tilt: float) -> None:
    """The streak test: on a plane at any tilt every neighbour lies on the centre's tangent plane, so both
    axes keep (nearly) their full kernel weight. The relative-depth weight it replaced, exp(-400 dz²),
    kept 0.02 of it along the tilt axis at 80° (it is the axis the depth changes along)."""
    gbuf, far, scale, offset = _plane_gbuffer(tilt)
    w = _axis_weights(denoise.BLUR, gbuf, far, scale, offset, radius=0.3)
    assert w["x"] > 0.9 and w["y"] > 0.9, w
    depth = packing.unpack_depth(gbuf, far)
    c = depth.shape[0] // 2
    rel = [(depth[c, c + k] - depth[c, c]) / depth[c, c] for k in (-2, -1, 1, 2)]
    old_x = sum(np.exp(-400 * r * r) * kw for r, kw in zip(rel, (0.5, 1, 1, 0.5), strict=True)) / 3.0
    if tilt >= 80:
        assert old_x < 0.1  # what the old blur did: almost no weight along x, a streak along y


def test_tent_box_kernel_removes_the_4x4_noise_on_a_plane() -> None:
    """A 4x4-periodic pattern (what the AO passes' tiled rotation noise leaves on a plane) comes out flat:
    every 5-tap window weighed 1/2, 1, 1, 1, 1/2 holds each phase with the same weight."""
    gbuf, far, scale, offset = _plane_gbuffer(30.0, size=48)
    tile = np.random.default_rng(3).uniform(0.3, 0.9, (4, 4))
    ao = np.tile(tile, (12, 12))
    # R large against the footprint (its 3-D extent, 0.5 R, leaves the kernel as it is)
    out = denoise.denoise(ao, gbuf, far, scale, offset, denoise.BLUR, radius=20.0, samples=16)
    inner = out[4:-4, 4:-4]
    assert inner.max() - inner.min() <= 2 / 255, (inner.min(), inner.max())
    assert abs(inner.mean() - tile.mean()) <= 1 / 255


def test_ssrts_wide_iteration_removes_the_super_tiles_8x8_pattern_on_a_plane() -> None:
    """ssrt's noise on a plane: a 4x4 tile whose four super-tile phases (2x2 tiles) are shifted
    apart (shaders/packing.glsl: tile_phase). Where R spans many texels the tiled filter (its wide iteration,
    taps 4 pixels apart over x then y, then the blur) leaves it flat; the blur alone leaves the phases'
    4-texel blocks; where R spans few texels (share 0) the tiled filter is the blur."""
    gbuf, far, scale, offset = _plane_gbuffer(30.0, size=64)
    rng = np.random.default_rng(5)
    tile = np.tile(rng.uniform(0.3, 0.7, (4, 4)), (2, 2))
    phase_shift = np.kron(np.array([[0.0, 0.15], [-0.1, 0.05]]), np.ones((4, 4)))
    ao = np.tile(tile + phase_shift, (8, 8))
    # R 20: 160-380 texels here (share 1); its 3-D extent (0.5 R) leaves the kernels as they are
    # (12 pixels in from the edges: the wide iteration's 8 and the blur's 2, and 2 more)
    tiled = denoise.denoise(ao, gbuf, far, scale, offset, denoise.TILED, radius=20.0, samples=16)[12:-12, 12:-12]
    blur = denoise.denoise(ao, gbuf, far, scale, offset, denoise.NARROW, radius=20.0, samples=16)[12:-12, 12:-12]
    # measured: 1 code apart (the roundings); the 5-tap blur alone 48 codes
    assert tiled.max() - tiled.min() <= 2 / 255, (tiled.min(), tiled.max())
    assert blur.max() - blur.min() >= 30 / 255, (blur.min(), blur.max())
    assert abs(tiled.mean() - ao.mean()) <= 1 / 255
    # R 0.05: under 2 texels, share 0
    small = denoise.denoise(ao, gbuf, far, scale, offset, denoise.TILED, radius=0.05, samples=16)
    assert np.array_equal(small, denoise.denoise(ao, gbuf, far, scale, offset, denoise.NARROW, radius=0.05, samples=16))


# The grain a wide kernel leaves of the narrow one's, white noise on a plane: by the kernels alone 0.71x for
# 7 taps (6.4 against 4.57 pixels' worth an axis) and 0.47x for 9 (9.8); measured with the surface weights
# 0.76x and 0.60x; gtao's (``wide``: its wide iteration, then 7 taps) 0.30x.
@pytest.mark.parametrize(
    ("f", "grain_ratio"),
    [(denoise.BLUR, 0.82), (denoise.NINE, 0.66), (denoise.WIDE, 0.4)],
    ids=["blur", "nine", "wide"],
)
def test_the_wide_kernel_fades_in_where_r_spans_many_texels_and_keeps_the_noise_cancelled(
    f: denoise.Filter, grain_ratio: float
) -> None:
    """The screen-space blur's kernel is the 5 taps where R spans up to 32 texels, the 7 (``blur``), 9
    (``nine``) or 7 after the wide iteration (``wide``) from 64, a mix between (per pixel,
    packing.radius_share): each cancels the 4x4 tile on a plane, and so does the mix; where no pixel reaches
    the fade the narrow filter runs alone (for_reach) with the same result."""
    gbuf, far, scale, offset = _plane_gbuffer(30.0, size=64)
    tile = np.random.default_rng(7).uniform(0.3, 0.9, (4, 4))
    ao = np.tile(tile, (16, 16)) + np.random.default_rng(8).normal(0.0, 0.05, (64, 64))  # the tile and grain
    ao = np.clip(ao, 0.0, 1.0)
    pos = packing.reconstruct_positions(gbuf, far, scale, offset)
    reach = denoise.reach_texels(gbuf, far, scale, 1.0)  # texels R 1 spans at the plane's nearest pixel
    farthest = reach * pos[..., 2].max() / pos[..., 2].min()  # and at its farthest (texels go as 1 / depth)
    spread = {}
    # R: no pixel in the fade; the nearest pixel half-way in; every pixel past it (the wide kernel alone)
    for case, radius in (("narrow", 31.0 / reach), ("half", 48.0 / reach), ("wide", 65.0 / farthest)):
        share = packing.radius_share(pos, scale, (64, 64), radius, f.fade_texels)
        assert {"narrow": share.max() == 0, "half": abs(share.max() - 0.5) < 1e-6, "wide": share.min() == 1}[case]
        out = denoise.denoise(ao, gbuf, far, scale, offset, f, radius=radius, samples=16)
        five = dataclasses.replace(denoise.NARROW, phase_balance=f.phase_balance)
        narrow = denoise.denoise(ao, gbuf, far, scale, offset, five, radius=radius, samples=16)
        inner, inner_narrow = out[8:-8, 8:-8], narrow[8:-8, 8:-8]
        assert np.array_equal(out, narrow) == (case == "narrow")  # out of the fade: the 5 taps alone
        # the grain: what is left of it about the flat value the tile averages to, less with the wider kernel
        spread[case] = float(np.sqrt(np.mean((inner - tile.mean()) ** 2)))
        narrow_spread = float(np.sqrt(np.mean((inner_narrow - tile.mean()) ** 2)))
        assert spread[case] <= narrow_spread + 1e-9
        # the tile's pattern: its 16 phases' means are alike (the grain averaged over 144 pixels a phase)
        phases = inner.reshape(12, 4, 12, 4).mean(axis=(0, 2))
        assert phases.max() - phases.min() < 0.02, phases
    assert spread["wide"] < grain_ratio * narrow_spread, (spread, narrow_spread)


def test_gtaos_wide_iteration_runs_first_fading_in_from_no_change_and_only_where_r_spans_many_texels() -> None:
    """denoise.WIDE: 5 taps 4 pixels apart before the 7 at step 1, each pixel's kernel from the centre tap
    alone (where R spans up to 32 texels) to the wide one (from 64); skipped where no pixel reaches the fade,
    and by the coarse schedule."""
    f = denoise.WIDE
    passes = f.passes()
    assert [(d, s) for d, s, _ in passes] == [((1, 0), 4), ((0, 1), 4), ((1, 0), 1), ((0, 1), 1)]
    wide, own = passes[0][2], passes[2][2]
    assert wide.offsets == (-2, -1, 0, 1, 2) and wide.slope_ridge == f.wide_ridge and not wide.wide_steps
    assert own.offsets == tuple(range(-3, 4)) and own.kernel == denoise.SEVEN_TAPS and own.slope_ridge is None
    kernel, narrow = wide.kernels()
    assert kernel.tolist() == [0.25, 0.25, 0.125]  # 1/2, 1, 1, 1, 1/2 at unit sum
    assert narrow is not None and narrow.tolist() == [1.0, 0.0, 0.0]  # no change at share 0
    assert f.for_reach(packing.SUPER_TILE_FROM * 0.99).wide_steps == ()
    assert f.for_reach(packing.SUPER_TILE_FROM * 1.01).wide_steps == (4,)
    coarse = f.for_depth_step(1.0, 1.0)  # the 16-bit depth step as large as R
    assert coarse.wide_steps == () and [s for _, s, _ in coarse.passes()] == [1, 1, 2, 2]
    # on a plane half-way into the fade: a pixel out of it is left as it was by the wide passes
    gbuf, far, scale, offset = _plane_gbuffer(30.0, size=64)
    ao = np.clip(0.6 + np.random.default_rng(3).normal(0.0, 0.05, (64, 64)), 0.0, 1.0)
    pos = packing.reconstruct_positions(gbuf, far, scale, offset)
    nrm = packing.unpack_normal(gbuf)
    surface = packing.unpack_mask(gbuf)
    radius = 48.0 / denoise.reach_texels(gbuf, far, scale, 1.0)
    share = packing.radius_share(pos, scale, (64, 64), radius, f.fade_texels)
    assert share.min() == 0.0 and share.max() > 0.4
    out = denoise.filter_pass(ao, pos, nrm, surface, (1, 0), 4, wide, radius, 16, far, scale)
    assert np.allclose(out[share == 0.0], ao[share == 0.0], atol=1e-9)
    # and where every pixel is past the fade, the wide kernel's fit keeps less of the grain
    radius = 65.0 / (denoise.reach_texels(gbuf, far, scale, 1.0) * pos[..., 2].max() / pos[..., 2].min())
    assert packing.radius_share(pos, scale, (64, 64), radius, f.fade_texels).min() == 1.0
    out = denoise.filter_pass(ao, pos, nrm, surface, (1, 0), 4, wide, radius, 16, far, scale)
    assert np.std(out[8:-8, 8:-8]) < 0.6 * np.std(ao[8:-8, 8:-8])  # measured 0.47 (one pass, along rows)


def _crease_gbuffer(tilt_deg: float, size: int = 64) -> tuple[np.ndarray, float, tuple, tuple]:
    """A packed G-buffer of a concave crease along the view's y axis through (0, 0, -3): two planes whose
    normals lean +-``tilt_deg`` from the view axis towards each other, receding to the crease."""
    far = 10.0
    scale, offset = (1.0, 1.0), (0.0, 0.0)
    rays = packing.view_rays(size, size, scale, offset)
    t = np.radians(tilt_deg)
    p0 = np.array([0.0, 0.0, -3.0])
    depth, normals = np.zeros((size, size)), np.zeros((size, size, 3))
    for side in (1.0, -1.0):  # the left face (x < 0), its normal towards +x; the right one
        n = np.array([side * np.sin(t), 0.0, np.cos(t)])
        d = (p0 @ n) / (rays @ n)
        on = (rays[..., 0] * d < 0) == (side > 0)
        depth[on], normals[on] = d[on], n
    return packing.pack(normals, depth, far), far, scale, offset


@pytest.mark.parametrize("tilt", [30.0, 45.0])
def test_the_tile_cancels_better_beside_a_crease_where_the_taps_keep_one_side(tilt: float) -> None:
    """Beside a concave crease the surface weights keep one face, so a pass's taps no longer hold the 4x4
    tile's phases alike and the plain mean showed the tile there (dotted lines along the cornell-box sample's
    creases at 512²); with each phase capped at the median phase's weight (phase_balance) less of it shows,
    and on the faces away from the crease nothing changes. R spans 67 texels at the nearest pixel."""
    gbuf, far, scale, offset = _crease_gbuffer(tilt)
    tile = np.random.default_rng(7).uniform(0.3, 0.9, (4, 4))
    ao = np.tile(tile, (16, 16))
    assert packing.unpack_mask(gbuf).all()
    glsl = (Path(__file__).parents[2] / "shaders" / "blur.frag").read_text()
    assert f"const float PHASE_FLOOR = {denoise.PHASE_FLOOR};" in glsl  # the twin caps as the shader does
    for f in (denoise.BLUR, denoise.NINE, denoise.WIDE):
        assert f.phase_balance
        rms = {}
        for case, filt in (("balanced", f), ("plain", dataclasses.replace(f, phase_balance=False))):
            dev = (denoise.denoise(ao, gbuf, far, scale, offset, filt, radius=4.0, samples=16) - tile.mean())[8:-8]
            rms[case] = [float(np.sqrt(np.mean(dev[:, cols] ** 2))) for cols in (slice(28, 36), slice(8, 20))]
        # measured, the crease's 8 columns: 0.0045-0.0049 against 0.0071-0.0076 (0.59-0.65x)
        assert rms["balanced"][0] < 0.72 * rms["plain"][0], (f.name, rms)
        assert abs(rms["balanced"][1] - rms["plain"][1]) < 1e-4 and rms["plain"][1] < 0.0015, (f.name, rms)


def test_convex_edge_neighbours_get_little_weight() -> None:
    """Two faces of a box edge, 90 degrees apart: a neighbour across the edge is off the centre's tangent
    plane and its normal is orthogonal, so it gets < 1% of its kernel weight."""
    p0, n0 = np.array([0.0, 0.0, -3.0]), np.array([0.0, 0.0, 1.0])
    across = np.array([0.01, 0.0, -3.01])  # one pixel away, on the other face (normal +x)
    w = denoise.tap_weight(
        p0, n0, across, np.array([1.0, 0, 0]), 1.0, 0.3, denoise.BLUR.plane, denoise.BLUR.normal_power, 0.0
    )
    same = denoise.tap_weight(
        p0, n0, np.array([0.01, 0.0, -3.0]), n0, 1.0, 0.3, denoise.BLUR.plane, denoise.BLUR.normal_power, 0.0
    )
    assert w < 0.01 and same > 0.99


def _valley_gbuffer(size: int = 64) -> tuple[np.ndarray, float, tuple, tuple, np.ndarray]:
    """A packed G-buffer of a concave crease seen head on: two planes through (0, 0, -3), their normals 45
    degrees either side of the view axis, meeting in the column at the image's centre; and each pixel's
    distance in columns to that crease."""
    far = 10.0
    scale, offset = (1.0, 1.0), (0.0, 0.0)
    rays = packing.view_rays(size, size, scale, offset)
    p0 = np.array([0.0, 0.0, -3.0])
    normals = [np.array([s * np.sqrt(0.5), 0.0, np.sqrt(0.5)]) for s in (1.0, -1.0)]
    hits = [(p0 @ n) / (rays @ n) for n in normals]  # the nearer plane is the one seen: a valley
    right = hits[1] < hits[0]
    n = np.where(right[..., None], normals[1], normals[0])
    g = packing.pack(n, np.minimum(*hits), far)
    columns = np.abs(np.arange(size) - (size - 1) / 2.0)[None, :].repeat(size, 0)
    return g, far, scale, offset, columns


def test_atrous_fit_keeps_the_crease_value_where_its_taps_keep_one_face() -> None:
    """AO falling linearly to its minimum at a concave crease (as it does): at the crease the a-trous's taps
    keep the centre's face alone, so their weighted mean is biased open by the slope over its footprint; the
    local-linear fit (slope_ridge) takes most of it away, and on the faces, where the taps lie about the centre
    and AO is linear, both are exact."""
    gbuf, far, scale, offset, columns = _valley_gbuffer()
    ao = 0.3 + 0.01 * columns
    mean = dataclasses.replace(denoise.ATROUS, slope_ridge=None)
    # R 10: its 3-D extent (0.3 R / sqrt(8)) leaves the kernel's footprint as it is
    out = {f: denoise.denoise(ao, gbuf, far, scale, offset, f, radius=10.0, samples=8) for f in (mean, denoise.ATROUS)}
    rows = slice(12, -12)
    crease = (columns < 1)[rows]
    faces = ((columns > 14) & (columns < 20))[rows]
    err = {f: (o - ao)[rows] for f, o in out.items()}
    # measured: the mean +0.0244 at the crease's two columns, the fit +0.0087 (its ridge shrinks the slope
    # by a third in each pass: less noise through the fit)
    assert err[mean][crease].mean() > 0.02, err[mean][crease].mean()
    assert err[denoise.ATROUS][crease].mean() < 0.45 * err[mean][crease].mean(), err[denoise.ATROUS][crease].mean()
    for e in err.values():
        assert np.abs(e[faces]).max() <= 1 / 255, np.abs(e[faces]).max()


def test_ssrts_wide_pairs_leave_a_crease_as_it_is_where_the_mean_opened_it() -> None:
    """ssrt's wide iteration (denoise.TILED: taps 4 pixels apart, each pair weighing the less of its two
    weights): within 4 pixels of a concave crease the taps across it are on the other face, so the pairs go
    and the pixel keeps its AO, where the weighted mean opened it and a straight-line fit extrapolated the
    concave profile open; away from the crease all three are the same."""
    gbuf, far, scale, offset, columns = _valley_gbuffer()
    ao = 0.3 + 0.3 * (1.0 - np.exp(-columns / 8.0))  # AO rising from the crease, concave, as it does
    pos = packing.reconstruct_positions(gbuf, far, scale, offset)
    nrm, surface = packing.unpack_normal(gbuf), packing.unpack_mask(gbuf)
    wide = denoise.TILED.wide_filter()
    assert wide.symmetric and wide.steps == (4,) and wide.offsets == (-2, -1, 0, 1, 2) and wide.slope_ridge is None
    assert packing.radius_share(pos, scale, (64, 64), 10.0, wide.fade_texels).min() == 1.0  # the wide kernel
    out = {}
    for case, f in (
        ("pairs", wide),
        ("mean", dataclasses.replace(wide, symmetric=False)),
        ("fit", dataclasses.replace(wide, symmetric=False, slope_ridge=0.1)),
    ):
        out[case] = (denoise.filter_pass(ao, pos, nrm, surface, (1, 0), 4, f, 10.0, 24, far, scale) - ao)[12:-12]
    c = columns[12:-12]
    near, away = c < 3.5, (c > 8.5) & (c < 14)  # (away: both taps of each pair on the centre's face)
    # measured within 4 columns of the crease: the pairs 0.0000, the mean +0.055..+0.079, the fit +0.012..+0.017
    assert np.abs(out["pairs"][near]).max() < 1e-4, np.abs(out["pairs"][near]).max()
    assert out["mean"][near].min() > 0.04 and out["fit"][near].min() > 0.008
    assert np.allclose(out["pairs"][away], out["mean"][away], atol=1e-3)
    with pytest.raises(ValueError, match="symmetric"):
        dataclasses.replace(denoise.NARROW, offsets=(-2, -1, 0, 1), kernel=(1.0, 1.0, 0.5), symmetric=True)


def test_atrous_first_pass_measures_its_extent_across_the_view_ray() -> None:
    """rtao's step-1 pass keeps a slanted wall's row neighbours: across the centre's view ray they lie within
    the extent as its column neighbours do, where the 3-D distance (along the ray too; its wider steps) gave
    them next to nothing at 80 degrees, so its noise streaked along the columns."""
    f = denoise.ATROUS
    assert f.extent_along(1) == (0.0, 0.0) and f.extent_along(2) == (1.0, 0.5) and f.extent_along(4) == (1.0, 1.0)
    assert f.for_resolution(0.5).extent_along(1) == (1.0, 1.0)  # (at half resolution it lost: filters.py)
    gbuf, far, scale, offset = _plane_gbuffer(80.0)
    pos = packing.reconstruct_positions(gbuf, far, scale, offset)
    nrm = packing.unpack_normal(gbuf)
    c = pos.shape[0] // 2
    radius, rays = 3.0, 8  # the extent about 3 pixels at the centre
    weights = {}
    for along in (0.0, 1.0):
        for axis, (dr, dc) in {"x": (0, 1), "y": (1, 0)}.items():
            q = (c + dr, c + dc)
            w = denoise.tap_weight(
                pos[c, c], nrm[c, c], pos[q], nrm[q], 1.0, radius, 1e3, 0, f.extent_for(rays), along=along
            )
            weights[along, axis] = float(w)
    # measured (x / y): 0.85 / 0.90 across the ray; 0.002 / 0.90 with the 3-D distance
    assert weights[0.0, "x"] > 0.8 and weights[0.0, "y"] > 0.8, weights
    assert weights[1.0, "x"] < 0.05 and weights[1.0, "y"] > 0.8, weights


def test_atrous_extent_shrinks_with_rays_and_limits_the_world_footprint() -> None:
    f = denoise.ATROUS
    assert f.extent_for(2) > f.extent_for(4) > f.extent_for(8) > 0
    assert denoise.BLUR.extent_for(16) == denoise.BLUR.extent_for(4) == denoise.BLUR.extent > 0  # fixed
    # a neighbour on the plane but 2 x extent R away gets exp(-4) of its kernel weight
    r = 0.5
    e = f.extent_for(4) * r
    w = denoise.tap_weight(
        np.zeros(3),
        np.array([0, 0, 1.0]),
        np.array([2 * e, 0, 0]),
        np.array([0, 0, 1.0]),
        1.0,
        r,
        f.plane,
        f.normal_power,
        f.extent_for(4),
    )
    assert abs(w - np.exp(-4)) < 1e-9


def test_denoised_rtao_at_4_rays_is_closer_to_many_rays_than_the_raw(pipeline) -> None:
    """What the a-trous filter is for: 4 rays a pixel filtered are far nearer the 1024-ray estimate than 4
    raw rays, over the pixels that are not wide open (measured on this view, 128x96: RMSE 0.125 raw,
    0.029 filtered)."""
    g = _scene()
    camera = make_camera(g, eye=(1.0, 0.9, 0.5), target=(-0.2, 0.3, -1.2), fov=60.0, width=128, height=96)
    mesh = MeshData(g.mesh_id, g.vertices, g.normals, g.faces)
    job = RenderJob(g.mesh_id, camera, "rtao", 4, 0.5, False, ("ao",), mesh=mesh)
    res = pipeline.render(dataclasses.replace(job, samples=1024))
    many = ao_float(res)
    raw = ao_float(pipeline.render(job))
    filtered = ao_float(pipeline.render(dataclasses.replace(job, blur=True)))
    mask = packing.unpack_mask(res.gbuffer) & (many < 0.97)
    assert mask.sum() > 1000
    rmse = {k: float(np.sqrt(np.mean((a[mask] - many[mask]) ** 2))) for k, a in (("raw", raw), ("filtered", filtered))}
    assert rmse["filtered"] < 0.3 * rmse["raw"], rmse
    assert rmse["filtered"] < 0.04, rmse


def test_flat_plane_stays_open_through_the_denoiser(pipeline) -> None:
    q = np.array([[-100, 0, -100], [-100, 0, 100], [100, 0, 100], [100, 0, -100]], float)
    g = geometry_from_arrays(q, np.array([[0, 1, 2], [0, 2, 3]]), normals="flat")
    camera = make_camera(g, eye=(0.0, 0.3, 2.0), target=(0, 0, 0), width=96, height=64)
    job = RenderJob(
        g.mesh_id, camera, "rtao", 4, 0.5, True, ("ao",), mesh=MeshData(g.mesh_id, g.vertices, g.normals, g.faces)
    )
    res = pipeline.render(job)
    mask = packing.unpack_mask(res.gbuffer)
    assert ao_float(res)[mask].min() >= 0.99


def test_coarse_depth_schedule_in_gl_matches_its_twin(pipeline) -> None:
    """Where the 16-bit depth step is a sizeable part of R (here R = 2 steps, step/R 0.5) the blur runs its
    coarse schedule (two iterations, no normal weight; denoise.COARSE_STEP_OVER_R): GL and the twin agree
    on it, and it is what for_depth_step gives there and only there. A far plane 10^4 units away makes the
    step 0.15, half of R = 0.3."""
    g = _scene()
    camera = make_camera(g, eye=(1.6, 1.1, 1.4), target=(-0.2, 0.4, -1.5), fov=70.0, width=96, height=80, far=10_000.0)
    step = camera.far / packing.DEPTH_LEVELS
    radius = 2.0 * step
    coarse = denoise.BLUR.for_depth_step(step, radius)
    assert coarse.steps == denoise.BLUR.coarse_steps and coarse.normal_floor == 1.0
    assert denoise.BLUR.for_depth_step(step, 100 * step) is denoise.BLUR  # step/R 0.01: as it was
    assert denoise.ATROUS.for_depth_step(step, radius) is denoise.ATROUS  # rtao traces the mesh: no coarse form
    job = RenderJob(
        g.mesh_id,
        camera,
        "hemisphere",
        16,
        radius,
        False,
        ("ao",),
        mesh=MeshData(g.mesh_id, g.vertices, g.normals, g.faces),
    )
    raw = pipeline.render(job)
    out = pipeline.render(dataclasses.replace(job, blur=True))
    twin = denoise.denoise(
        ao_float(raw), raw.gbuffer, camera.far, camera.scale, camera.offset, denoise.BLUR, radius, 16
    )
    d = np.abs(twin * 255 - out.ao.astype(np.float64))
    # measured: at most one code apart, 87% equal (two iterations: one more half-float rounding between)
    assert d.max() <= 1.0 + 1e-6 and (d < 0.5).mean() > 0.8, (d.max(), (d < 0.5).mean())
    # the one-iteration surface-aware schedule gives another image there
    fine = denoise.denoise(
        ao_float(raw),
        raw.gbuffer,
        camera.far,
        camera.scale,
        camera.offset,
        dataclasses.replace(denoise.BLUR, coarse_steps=()),
        radius,
        16,
    )
    assert np.abs(fine - twin).mean() > 0.002, np.abs(fine - twin).mean()


def _stored_and_one_pixel(pipeline, job: RenderJob) -> tuple[np.ndarray, np.ndarray]:
    """The job's AO through stored pairs and through a pixel a fragment (what a GL 3.3 context runs): the same
    bytes, and a real AO image, not a constant."""
    assert pipeline.image_stores  # llvmpipe is GL 4.5, as NVIDIA's driver
    stored = pipeline.render(job).ao
    pipeline.image_stores = False
    try:
        one = pipeline.render(job).ao
    finally:
        pipeline.image_stores = True
    assert stored is not None and one is not None and np.array_equal(stored, one)
    assert len(np.unique(one)) > 8
    return stored, one


@pytest.mark.parametrize(
    ("method", "size", "changes"),
    [
        ("rtao", (96, 80), {}),  # the a-trous at steps 1, 2, 4
        ("rtao", (45, 31), {}),  # odd: runs of pairs cut by the image's last column and row
        ("rtao", (97, 61), {"ao_scale": 0.5}),  # half resolution: the last pass keeps the guided texel
        ("hemisphere", (96, 80), {"ao_scale": 0.5}),
        ("ssrt", (96, 80), {"radius": 2.0, "ao_scale": 0.5}),  # its wide iteration at half resolution
        ("hemisphere", (97, 61), {"ao_scale": 0.5, "blur": False}),  # the upsample's stored quads alone
        ("rtao", (45, 31), {"formats": {"ao": "float32"}}),  # RGBA32F guided texels, an R32F result
        ("rtao", (96, 80), {"normal_encoding": "view"}),
        ("gtao", (96, 80), {"radius": 2.0}),  # its wide iteration at step 4 as pairs, then the blocked blur
        ("ssrt", (96, 80), {"radius": 2.0}),  # its symmetric wide iteration, then the blocked blur
    ],
)
def test_stored_pairs_give_the_one_pixel_passes_bit_for_bit(pipeline, method: str, size, changes: dict) -> None:
    """blur.frag's stored pairs (gl_passes.STORED_PAIRS: two pixels a fragment, image stores, GL 4.2), which run
    every pass the blocked blur does not, and at half resolution upsample.frag's stored quads (four full
    pixels a fragment), against a pixel a fragment (what a GL 3.3 context runs)."""
    radius = changes.pop("radius", 0.5)
    stored, one = _stored_and_one_pixel(
        pipeline, dataclasses.replace(_room_job(method, size, blur=True, radius=radius), **changes)
    )
    assert stored.shape == one.shape == (size[1], size[0])


def test_coarse_schedule_through_stored_pairs(pipeline) -> None:
    """The coarse schedule (steps 1 and 2, no normal weight) runs as stored pairs too: bit for bit."""
    g = _scene()
    camera = make_camera(g, eye=(1.6, 1.1, 1.4), target=(-0.2, 0.4, -1.5), fov=70.0, width=61, height=45, far=10_000.0)
    radius = 2.0 * camera.far / packing.DEPTH_LEVELS
    mesh = MeshData(g.mesh_id, g.vertices, g.normals, g.faces)
    job = RenderJob(g.mesh_id, camera, "hemisphere", 16, radius, True, ("ao",), mesh=mesh)
    _stored_and_one_pixel(pipeline, job)


def _rtao_wall_noise(pipeline, seeds: int = 6) -> tuple[float, float, float]:
    """rtao/medium's noise on the cornell-box sample's side walls at 512² (one frame less the mean over
    ``seeds`` seeds, where the truth is not open): its RMS in thousandths and its correlation 2 columns and 2
    rows apart."""
    job = sample_job("cornell-box", 512, "rtao")
    frames = [ao_of(pipeline.render(dataclasses.replace(job, seed=k))) for k in range(seeds)]
    res = pipeline.render(job)
    noise = frames[0] - np.mean(frames, axis=0)
    wall = packing.unpack_mask(res.gbuffer) & (np.abs(packing.unpack_normal(res.gbuffer)[..., 0]) > 0.9)
    wall &= np.mean(frames, axis=0) < 0.97  # where the wall is occluded at all
    corr = []
    for axis in (1, 0):
        w = wall & np.roll(wall, -2, axis=axis)
        corr.append(float(np.corrcoef(noise[w], np.roll(noise, -2, axis=axis)[w])[0, 1]))
    return 1000 * float(np.sqrt(np.mean(noise[wall] ** 2))), corr[0], corr[1]


def test_rtaos_noise_on_a_slanted_wall_is_not_streaked(pipeline, monkeypatch) -> None:
    """Its first passes measure the extent across the view ray (filters.ATROUS.along_shares): on the side walls,
    seen at a slant, a row's neighbours then count as a column's do, and the noise no longer lines up down the
    wall. Measured (RMS in thousandths, correlation over 2 columns / 2 rows): 5.14, 0.50 / 0.83; with the 3-D
    distance in every pass 6.12, 0.33 / 0.84. With the hash's white noise for the rays (ray_pattern.screen_randoms
    replaced it) 8.31, 0.65 / 0.90 and 9.63, 0.46 / 0.91 (the first pass alone across the ray: 8.91, 0.58 /
    0.91): the screen pattern's noise is finer, so it correlates less over 2 pixels either way."""
    rms, along_rows, along_columns = _rtao_wall_noise(pipeline)
    monkeypatch.setitem(denoise.FILTERS, "atrous", dataclasses.replace(denoise.ATROUS, along_shares=()))
    rms_3d, along_rows_3d, _ = _rtao_wall_noise(pipeline)
    assert along_rows > along_rows_3d + 0.15 and rms < 0.92 * rms_3d, (rms, along_rows, rms_3d, along_rows_3d)
    assert along_rows > 0.45 and rms < 5.6, (rms, along_rows, along_columns)


def test_atrous_second_pass_widens_along_the_ray_only_where_its_taps_keep_the_surface() -> None:
    """Its step-2 pass keeps half the along-ray distance where all its taps lie on the centre's surface (normals
    within EVEN_COS), the full 3-D distance where one is across a crease: there the wider pass opened concave
    creases (filters.py: ATROUS)."""
    f = denoise.ATROUS
    gbuf = _crease_gbuffer(45.0)[0]
    nrm = packing.unpack_normal(gbuf)
    surface = packing.unpack_mask(gbuf)
    along = denoise._along_share(nrm, surface, (1, 0), 2, f)
    c = gbuf.shape[1] // 2
    row = np.asarray(along)[gbuf.shape[0] // 2]
    # the step-2 pass reaches 4 pixels either side: within them of the crease the full distance, beyond half
    assert np.all(row[c - 3 : c + 3] == 1.0) and np.all(row[8 : c - 6] == 0.5) and np.all(row[c + 6 : -8] == 0.5), row
    assert denoise._along_share(nrm, surface, (1, 0), 1, f) == 0.0  # the first pass: across the ray everywhere
