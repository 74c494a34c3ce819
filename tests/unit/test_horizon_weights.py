"""The weights the horizon methods divide by (service/render/horizon_weights.py, the shaders' twin): gtao's
open-hemisphere term averages exactly 1 over the slice angle, and hbao's 8-azimuth mean of |n_p| is close to
the true mean, so that a 16-sample pixel (one pair, one slice) adds its share of the integral; and the slices
drawn from the bins of |n_p| keep that expectation with less spread."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from service.render import packing
from service.render.hemisphere import EDGE_DEPTH_SHARE as HEMI_EDGE_DEPTH_SHARE
from service.render.horizon_weights import (
    BEHIND_DEPTH,
    GTAO_BEHIND_R,
    GTAO_EDGE_FLOOR,
    HBAO_BEHIND_R,
    HBAO_EDGE_SHARE,
    HBAO_THIN_GUESS,
    SLICE_BINS,
    behind_points,
    gtao_open_weight,
    hbao_mean_weight,
    hbao_weighed_distance,
    projected_normal,
    slice_angle,
    slice_bins,
)
from service.render.packing import edge_on_share


def _gtao_share(ns: np.ndarray, delta: np.ndarray, floor: float = GTAO_EDGE_FLOOR) -> np.ndarray:
    """gtao's share of its thin-occluder guess, a sample seen along +z (edge_on_share is scale-free in s)."""
    return edge_on_share(ns, np.array([0.0, 0.0, 1.0]), delta, floor)


FINE = (np.arange(20000) + 0.5) / 20000 * np.pi


def _frame(tilt: float, azimuth: float, off_axis: float) -> tuple[np.ndarray, np.ndarray]:
    """A view vector off the camera axis by ``off_axis`` and a normal tilted from it by ``tilt``."""
    v = np.array([np.sin(off_axis), 0.0, np.cos(off_axis)])
    a = np.cross(v, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(v, a)
    n = np.cos(tilt) * v + np.sin(tilt) * (np.cos(azimuth) * a + np.sin(azimuth) * b)
    return n, v


@pytest.mark.parametrize("tilt", [0.0, 0.3, 0.8, 1.2, 1.5])
@pytest.mark.parametrize("off_axis", [0.0, 0.4])
def test_gtaos_open_term_averages_one_over_the_slice_angle(tilt: float, off_axis: float) -> None:
    for azimuth in (0.0, 0.7, 2.0):
        n, v = _frame(tilt, azimuth, off_axis)
        if off_axis == 0.0:
            assert gtao_open_weight(n, v, FINE).mean() == pytest.approx(1.0, abs=1e-6)
        else:  # equal steps of screen angle are not of the slice angle about an off-axis v (GTAO's own
            # approximation): measured within 2.7% at 23 degrees off axis (6% at 34, a wide view's corner)
            assert gtao_open_weight(n, v, FINE).mean() == pytest.approx(1.0, abs=0.03)


@pytest.mark.parametrize("tilt", [0.0, 0.3, 0.8, 1.2, 1.45])
def test_hbaos_eight_azimuths_give_the_mean_weight(tilt: float) -> None:
    for azimuth in (0.0, 0.3, 1.1):
        n, v = _frame(tilt, azimuth, 0.3)
        exact = projected_normal(n, v, FINE)[0].mean()
        # measured: within 1e-5 up to 1.2 rad of tilt, 0.2% at 1.45 (a surface seen nearly edge-on)
        assert hbao_mean_weight(n, v) == pytest.approx(exact, rel=5e-3)


def test_one_pair_or_slice_divided_by_its_own_weight_is_another_estimator() -> None:
    """Why the shaders divide by the mean weight: where occlusion depends on the direction, the plain mean
    of a slice's occluded share (what dividing by its own weight leaves at one slice a pixel) differs from the
    weighted mean the many-slice estimate converges to."""
    n, v = _frame(1.0, 0.0, 0.0)
    w = gtao_open_weight(n, v, FINE)
    phi = FINE
    share = (np.abs(np.cos(phi)) > np.sqrt(0.5)).astype(float)  # the slices nearer the tilt occluded
    weighted = (w * share).mean() / w.mean()
    assert share.mean() == pytest.approx(0.5) and weighted == pytest.approx(0.631, abs=1e-3)


def test_gtaos_thin_occluder_guess_is_for_faces_seen_face_on() -> None:
    in_front = np.array([0.0, 0.0, 0.3])  # the sample 0.3 nearer the eye than p
    # a slat's face seen face-on, p behind it: the whole guess
    assert _gtao_share(np.array([0.0, 0.0, 1.0]), in_front + np.array([0.1, 0.0, 0.0])) == 1.0
    # a wall seen edge-on that faces p (p on its front side, as at a crease): the floor
    wall = np.array([1.0, 0.0, 0.0])
    assert _gtao_share(wall, np.array([-0.2, 0.0, 0.3])) == pytest.approx(0.5)
    # the same wall with p behind its plane: not a face p sees, the whole guess
    assert _gtao_share(wall, np.array([0.2, 0.0, 0.3])) == 1.0
    # between: with the square of |n.v|, monotonic
    tilts = np.linspace(0.0, np.pi / 2, 7)
    ns = np.stack([np.sin(tilts), np.zeros_like(tilts), np.cos(tilts)], axis=-1)
    shares = _gtao_share(ns, np.array([-0.5, 0.0, -0.1]))  # p on the front of every plane
    assert np.all(np.diff(shares) < 0) and shares[0] == pytest.approx(1.0) and shares[-1] == pytest.approx(0.5)
    assert _gtao_share(ns, np.array([-0.5, 0.0, -0.1]), floor=1.0) == pytest.approx(np.ones(7))


def test_the_twins_constants_are_the_shaders() -> None:
    shaders = Path(__file__).resolve().parents[2] / "shaders"
    hbao = (shaders / "ao_hbao.frag").read_text()
    gtao = (shaders / "ao_gtao.frag").read_text()
    for shader in (hbao, gtao):
        assert "slice_bins(n, v, wq, w_sum);" in shader and "#define IMPORTANCE 1" in shader
    assert float(re.search(r"#define EDGE_FLOOR ([0-9.]+)", gtao).group(1)) == GTAO_EDGE_FLOOR
    assert float(re.search(r"#define THIN_GUESS ([0-9.]+)", hbao).group(1)) == HBAO_THIN_GUESS
    assert float(re.search(r"#define EDGE_SHARE ([0-9.]+)", hbao).group(1)) == HBAO_EDGE_SHARE
    assert float(re.search(r"#define BEHIND_R ([0-9.]+)", hbao).group(1)) == HBAO_BEHIND_R
    assert float(re.search(r"#define BEHIND_R ([0-9.]+)", gtao).group(1)) == GTAO_BEHIND_R
    for shader in (hbao, gtao):
        assert float(re.search(r"#define BEHIND_DEPTH ([0-9.]+)", shader).group(1)) == BEHIND_DEPTH
    packing_glsl = (shaders / "packing.glsl").read_text()
    assert f"const int BEHIND_POINTS = {packing.BEHIND_POINTS};" in packing_glsl
    assert f"const int SLICE_BINS = {SLICE_BINS};" in packing_glsl
    hemisphere = (shaders / "ao_hemisphere.frag").read_text()
    assert float(re.search(r"#define EDGE_DEPTH_SHARE ([0-9.]+)", hemisphere).group(1)) == HEMI_EDGE_DEPTH_SHARE


def test_hbaos_attenuation_distance_grows_for_slats_and_shrinks_for_receding_walls() -> None:
    p = np.array([0.0, 0.0, -4.0])
    h = np.array([0.1, 0.0, 0.6])  # a sample 0.6 nearer the eye than p
    s = p + h
    true = np.linalg.norm(h)
    # a slat seen face-on, p behind it: the depth offset grown by the guess
    face_on = hbao_weighed_distance(h, np.array([0.0, 0.0, 1.0]), s)
    assert face_on == pytest.approx(np.hypot(0.1, 0.6 * (1 + HBAO_THIN_GUESS)))
    # a wall seen edge-on that faces p: the depth offset at the edge share (and its guess), nearer than the truth
    wall = np.array([-1.0, 0.0, 0.0])
    edge_on = hbao_weighed_distance(h, wall, s)
    assert edge_on < true < face_on
    share = HBAO_EDGE_SHARE + (1 - HBAO_EDGE_SHARE) * (wall @ s) ** 2 / (s @ s)
    assert edge_on == pytest.approx(np.hypot(0.1, 0.6 * share * (1 + HBAO_THIN_GUESS * share)))
    # nothing guessed, nothing shared: the true distance
    assert hbao_weighed_distance(h, wall, s, guess=0.0, edge=1.0) == pytest.approx(true)


def test_the_solid_behind_a_sample_beyond_r_is_its_eye_ray_within_r_and_the_guess() -> None:
    radius = 0.5
    p = np.array([0.0, 0.0, -4.0])
    s = np.array([0.2, 0.0, -3.2])  # a box's front edge 0.8 nearer the eye: beyond R, its ray passing p at 0.25
    h = s - p
    assert np.linalg.norm(h) > radius
    pts = behind_points(h, s, radius)
    assert pts.shape == (3, 3)
    d = s / np.linalg.norm(s)
    t = (pts - h) @ d
    # on s's eye ray past s, within R of p, within the guess (R, and a quarter of s's depth)
    assert np.allclose(np.cross(pts - h, d), 0.0, atol=1e-12) and np.all(t > 0)
    assert np.all(np.linalg.norm(pts, axis=1) < radius + 1e-12)
    assert t.max() <= min(HBAO_BEHIND_R * radius, BEHIND_DEPTH * 3.2) + 1e-12
    # brute force along the ray: the part inside R and the guess starts where the first point's third begins
    ts = np.linspace(0.0, 2.0, 200001)
    inside = (np.linalg.norm(h + ts[:, None] * d, axis=1) < radius) & (ts <= HBAO_BEHIND_R * radius)
    te, tc = ts[inside].min(), -(d @ h)
    assert t[0] == pytest.approx(te + (min(tc, HBAO_BEHIND_R * radius) - te) / 3, abs=1e-4)
    assert t[-1] == pytest.approx(min(tc, HBAO_BEHIND_R * radius, BEHIND_DEPTH * 3.2))
    # a ray that passes p by more than R, a sample farther than p (its ray leaves p), a guess too thin to reach R,
    # a sample too near the eye for the depth's share: none
    assert behind_points(np.array([0.6, 0.0, 0.8]), p + np.array([0.6, 0.0, 0.8]), radius).shape == (0, 3)
    assert behind_points(np.array([0.3, 0.0, -0.6]), p + np.array([0.3, 0.0, -0.6]), radius).shape == (0, 3)
    assert behind_points(h, s, radius, behind_r=0.1).shape == (0, 3)
    near = np.array([0.0, 0.0, -0.3])  # p at depth 1: its ray enters R 0.2 past it, the guess 0.075
    assert behind_points(near - np.array([0.0, 0.0, -1.0]), near, radius).shape == (0, 3)
    # orthographic: the ray runs down -z
    ortho = behind_points(h, s, radius, orthographic=True)
    assert np.allclose(ortho[:, :2], h[:2]) and np.all(ortho[:, 2] < h[2])


def test_the_end_of_the_solid_behind_is_the_spans_last_point() -> None:
    """packing.behind_end_z (hbao's next-sample test, without the span's square root) is the depth of
    behind_span's t_out point wherever the span exists, and 1e30 where the ray never comes within R."""
    rng = np.random.default_rng(3)
    radius, found = 0.5, 0
    for _ in range(400):
        p = np.array([*rng.uniform(-1, 1, 2), -rng.uniform(2, 6)])
        s = p + rng.normal(0, 0.6, 3)
        if s[2] >= -0.1:
            continue
        h = s - p
        end = packing.behind_end_z(h, s, radius, HBAO_BEHIND_R, BEHIND_DEPTH)
        span = packing.behind_span(h, s, radius, HBAO_BEHIND_R, BEHIND_DEPTH)
        if span is not None:
            d, _, t_out = span
            assert end == pytest.approx(s[2] + t_out * d[2])
            found += 1
        d = s / np.linalg.norm(s)
        tc = -(d @ h)
        if tc <= 0 or np.sum((h + tc * d) ** 2) >= radius**2:
            assert end == 1e30
    assert found > 20


@pytest.mark.parametrize("tilt", [0.0, 0.8, 1.45])
def test_the_slice_bins_are_the_projected_normal_at_their_centres(tilt: float) -> None:
    for azimuth in (0.0, 0.7, 2.0):
        n, v = _frame(tilt, azimuth, 0.4)
        centres = (np.arange(SLICE_BINS) + 0.5) / SLICE_BINS * np.pi
        assert slice_bins(n, v) == pytest.approx(np.maximum(projected_normal(n, v, centres)[0], 1e-4), abs=1e-9)


def test_slices_drawn_by_their_weight_keep_the_expectation_with_less_spread() -> None:
    """packing.glsl's slice_angle: the quantiles of the bins' density, each slice weighed by |n_p| over its
    bin's. For a surface seen at a slant with the occlusion on one side, the mean over the quantiles is the
    evenly drawn slices' weighted mean (what ao_hbao.frag and ao_gtao.frag estimate); at the 4x4 tile's 16
    rotations, one slice a pixel, the estimates spread far less."""
    n, v = _frame(1.3, 0.4, 0.3)
    w = slice_bins(n, v)
    share = lambda phi: (np.cos(phi - 0.5) > 0.3).astype(float)  # noqa: E731 (the slices towards an occluder)
    q = (np.arange(200000) + 0.5) / 200000
    phi, bin_w = slice_angle(w, q)
    assert np.all(np.diff(phi) >= 0) and 0.0 <= phi[0] < 1e-4 and np.pi - 1e-4 < phi[-1] <= np.pi
    pn = projected_normal(n, v, phi)[0]
    drawn = (pn / bin_w * w.mean() * share(phi)).mean()
    pn_even = projected_normal(n, v, FINE)[0]
    assert drawn == pytest.approx((pn_even * share(FINE)).mean(), abs=2e-4)
    # per rotation: what one slice adds (divided by the mean weight, as the shaders divide)
    u = (np.arange(16) + 0.5) / 16
    phi16, bin16 = slice_angle(w, u)
    drawn16 = projected_normal(n, v, phi16)[0] / bin16 * w.mean() * share(phi16) / w.mean()
    even16 = projected_normal(n, v, u * np.pi)[0] * share(u * np.pi) / w.mean()
    # measured: the spread 0.62 evenly, 0.49 drawn (what is left is the occluder's side, not the weight)
    assert drawn16.std() < 0.85 * even16.std(), (drawn16.std(), even16.std())
    # where nothing but the weight varies (the whole circle occluded), a drawn slice weighs about its bin's
    # share (measured: spread 0.08, at most 0.23 off 1 where |n_p| turns fastest within a bin) where evenly
    # drawn ones weigh 0.41 .. 1.46 (spread 0.37)
    whole = projected_normal(n, v, phi16)[0] / bin16
    even = projected_normal(n, v, u * np.pi)[0] / w.mean()
    assert whole.std() < 0.1 and np.abs(whole - 1).max() < 0.3 and even.std() > 0.3, (whole.std(), even.std())
