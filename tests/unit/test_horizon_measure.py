"""The horizon methods' per-direction measure (service/render/horizon.py, the twin of shaders/ao_hbao.frag's
and ao_gtao.frag's closed forms): against quadrature, and on a wedge seen in perspective, where the march's
planes hold the view vector and not the normal."""

from __future__ import annotations

import numpy as np
import pytest

from service.render import horizon


@pytest.mark.parametrize("gamma", [-1.2, -0.4, 0.0, 0.3, 1.1])
@pytest.mark.parametrize("h", [-2.0, -0.7, 0.5, 1.5, 2.4])
def test_the_slice_arc_is_its_integral(h: float, gamma: float) -> None:
    t = np.linspace(0.0, h, 20001)
    f = np.cos(t - gamma) * np.abs(np.sin(t))
    quad = float(np.sum((f[1:] + f[:-1]) * np.diff(t)) / 2)
    assert horizon.slice_arc(h, gamma) == pytest.approx(np.sign(h) * quad, abs=1e-7)  # the arc's measure either side


def test_an_open_slice_sums_to_the_open_quadrature_and_a_full_horizon_to_nothing() -> None:
    g = np.linspace(-1.4, 1.4, 29)
    vis_plus, open_plus = horizon.hbao_visible(0.0, g)
    vis_minus, open_minus = horizon.hbao_visible(0.0, -g)  # the opposite direction sees the slice's other side
    assert np.allclose(vis_plus, open_plus) and np.allclose(vis_minus, open_minus)
    assert np.allclose(open_plus + open_minus, np.cos(g) + g * np.sin(g))  # gtao's normaliser
    vis, _ = horizon.hbao_visible(1.0, g)  # horizon at the normal's side of the zenith: nothing visible past v
    assert np.all(vis <= horizon.slice_arc(np.maximum(g, 0.0), g) + 1e-12)


# The cornell box's back wall beside its side wall (camera-space: back wall z = -4.6 facing +z, side wall
# x = -1 facing +x), a 512-pixel, 40-degree camera at the origin, R = 0.4: the pixels of the back wall 6 to 24
# columns from the crease and 75 rows off the axis (v 12 degrees off n).
F = 256 / np.tan(np.radians(20.0))
R = 0.4


def _surface(px: np.ndarray, py: np.ndarray) -> np.ndarray:
    rx, ry = (px - 256) / F, (py - 256) / F
    back = np.stack([rx * 4.6, ry * 4.6, np.full_like(rx, -4.6)], -1)
    t = -1.0 / np.minimum(rx, -1e-9)
    side = np.stack([np.full_like(rx, -1.0), ry * t, -t], -1)
    return np.where((rx * 4.6 >= -1.0)[..., None], back, side)


def _estimates(px: float, py: float, dirs: int = 64, steps: int = 1200) -> tuple[float, float]:
    """(the slice measure, the azimuth measure) with exact horizons: each direction's highest point within R
    above the tangent plane along its screen line, its elevation measured in the sample's own plane."""
    p = _surface(np.array(px), np.array(py))
    n = np.array([0.0, 0.0, 1.0])
    v = -p / np.linalg.norm(p)
    ppu = F / -p[2]
    vis = opn = azi = weight = 0.0
    for a in 2 * np.pi * (np.arange(dirs) + 0.5) / dirs:
        d = np.array([np.cos(a), np.sin(a), 0.0])
        axis = np.cross(d, v)
        axis /= np.linalg.norm(axis)
        pn = n - axis * (n @ axis)
        pn_len = float(np.linalg.norm(pn))
        ortho = d - (d @ v) * v
        gamma = float(np.sign(ortho @ pn) * np.arccos(np.clip(pn @ v / pn_len, 0.0, 1.0)))
        s = np.linspace(1e-3, 1.2, steps)
        h = _surface(px + s * R * ppu * d[0], py + s * R * ppu * d[1]) - p
        dist = np.linalg.norm(h, axis=1)
        a_ = np.cross(h, v)
        nq = np.sqrt(np.maximum(1 - (a_ @ n) ** 2 / np.maximum((a_ * a_).sum(1), 1e-30), 0.0))
        sin_e = np.where((dist < R) & (h @ n > 0), np.clip((h @ n) / (np.maximum(nq, 0.1) * dist), 0, 1), 0.0)
        s2 = float(sin_e.max()) ** 2
        v_, o_ = horizon.hbao_visible(s2, gamma)
        vis, opn = vis + pn_len * float(v_), opn + pn_len * float(o_)
        azi, weight = azi + pn_len * (1 - s2), weight + pn_len
    return vis / opn, azi / weight


def _truth(px: float, py: float, rays: int = 400000) -> float:
    """Cosine-weighted rays about n = +z from the pixel's point, occluded where they meet either wall within R."""
    p = _surface(np.array(px), np.array(py))
    rng = np.random.default_rng(3)
    u, phi = rng.random(rays), 2 * np.pi * rng.random(rays)
    w = np.stack([np.sqrt(u) * np.cos(phi), np.sqrt(u) * np.sin(phi), np.sqrt(1 - u)], -1)
    with np.errstate(divide="ignore"):
        t = (-1.0 - p[0]) / w[:, 0]
    return float(1.0 - np.mean((t > 0) & (t < R)))


@pytest.mark.parametrize("column", [108.5, 112.5, 120.5, 130.5])
def test_the_slice_measure_is_exact_on_a_wedge_in_perspective_and_the_azimuth_one_is_not(column: float) -> None:
    """Measured: truth 0.556 / 0.598 / 0.679 / 0.775; the slice measure +0.0018 to +0.0024 off, the azimuth
    measure +0.066 / +0.055 / +0.038 / +0.022 too open (its bias shrinks with the distance to the crease)."""
    truth = _truth(column, 256 + 75.5)
    sliced, azimuth = _estimates(column, 256 + 75.5)
    assert abs(sliced - truth) < 0.005, (sliced, truth)
    assert azimuth - truth > 0.015, (azimuth, truth)
