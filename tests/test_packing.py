"""The NumPy twin of the GLSL packing: round trips within the quantisation steps."""

from __future__ import annotations

import numpy as np

from service.render import packing


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_depth_round_trip_within_one_step() -> None:
    far = 37.5
    d = np.random.default_rng(0).uniform(0, far / 1.02, 100_000)
    n = np.tile([0.0, 0.0, 1.0], (d.size, 1))
    back = packing.unpack_depth(packing.pack(n, d, far), far)
    assert np.abs(back - d).max() <= 0.5 * far / 65535 + 1e-12


def test_normal_round_trip_within_the_8_bit_step() -> None:
    rng = np.random.default_rng(1)
    n = _unit(rng.normal(size=(100_000, 3)))
    n[:, 2] = np.abs(n[:, 2])  # only camera-facing normals are representable
    tex = packing.pack(n, np.ones(len(n)), 2.0)
    # x, y each stored within half an 8-bit step of [-1, 1]; z follows from them.
    assert np.abs(tex[:, :2] / 255 * 2 - 1 - n[:, :2]).max() <= 1 / 255 + 1e-9
    back = packing.unpack_normal(tex)
    ang = np.degrees(np.arccos(np.clip((back * n).sum(1), -1, 1)))
    facing = n[:, 2] > 0.2  # away from the silhouette, where z is ill-conditioned in x, y
    assert np.percentile(ang[facing], 99) < 1.0 and ang[facing].max() < 2.0


def test_background_is_distinct_from_every_surface_depth() -> None:
    far = 1.0
    t = packing.pack(np.array([[0, 0, 1.0]]), np.array([far * 10]), far)  # beyond far clamps to 65534
    assert packing.unpack_code(t)[0] == 65534
    bg = packing.BACKGROUND_TEXEL[None]
    assert not packing.unpack_mask(bg)[0]
    assert packing.depth_image(bg)[0] == 65535


def test_position_reconstruction_matches_projection() -> None:
    w, h = 64, 48
    scale, offset = (1.7, 2.1), (0.05, -0.1)
    far = 10.0
    rng = np.random.default_rng(2)
    depth = rng.uniform(1, 9, (h, w))
    tex = packing.pack(np.tile([0, 0, 1.0], (h, w, 1)), depth, far)
    p = packing.reconstruct_positions(tex, far, scale, offset)
    # Projecting the rebuilt point lands on its own pixel centre.
    ndc_x = scale[0] * p[..., 0] / -p[..., 2] + offset[0]
    ndc_y = scale[1] * p[..., 1] / -p[..., 2] + offset[1]
    col = (ndc_x + 1) / 2 * w - 0.5
    row = (1 - ndc_y) / 2 * h - 0.5
    assert np.allclose(col, np.arange(w)[None, :], atol=1e-9)
    assert np.allclose(row, np.arange(h)[:, None], atol=1e-9)
    assert np.abs(-p[..., 2] - depth).max() <= 0.5 * far / 65535 + 1e-12
