"""NumPy twins of how the horizon methods weigh their directions (shaders/ao_hbao.frag, ao_gtao.frag), for
tests: a pixel marches one screen direction pair (hbao) or one slice (gtao) at its 16-sample preset, so what
it adds is divided by the weight a direction has on average, not by its own (which would cancel); and how
far hbao's attenuation weighs a sample (both thin-occluder guesses share packing.py's edge_on_share, gtao's
with GTAO_EDGE_FLOOR); and the points of hbao's guess of the solid behind a sample beyond R; and how both
draw their slices' angles from the density of |n_p| (packing.glsl: slice_bins, slice_angle).

Camera space; ``v`` the unit vector from the point to the eye, ``n`` the unit normal, ``phi`` the screen
angle of a direction (dir = (cos phi, sin phi, 0)), as the shaders take them."""

from __future__ import annotations

import numpy as np

from service.render import packing

SLICE_BINS = 8  # packing.glsl: SLICE_BINS, hbao's quadrature of the mean weight and both methods' slice density


def projected_normal(n: np.ndarray, v: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(|n_p|, gamma) for each phi: the length of n projected into the plane through v and the screen
    direction phi, and its signed angle from v in that plane (gtao's slice; hbao's march plane is the same)."""
    phi = np.asarray(phi, dtype=np.float64)
    d = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=-1)
    ortho = d - (d @ v)[..., None] * v
    axis = np.cross(ortho, v)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    pn = n - (axis @ n)[..., None] * axis
    length = np.linalg.norm(pn, axis=-1)
    cos_n = np.clip((pn @ v) / np.maximum(length, 1e-12), 0.0, 1.0)
    gamma = np.sign((ortho * pn).sum(-1)) * np.arccos(cos_n)
    return length, gamma


def gtao_open_weight(n: np.ndarray, v: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """|n_p| (cos gamma + gamma sin gamma): what a slice adds for the open hemisphere. Its mean over phi is 1,
    which lets ao_gtao.frag estimate AO as 1 - mean |n_p| (open - visible) at any slice count."""
    length, gamma = projected_normal(n, v, phi)
    return length * (np.cos(gamma) + gamma * np.sin(gamma))


def slice_bins(n: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(SLICE_BINS,) |n_p| at the bins' centres (k + 0.5) / SLICE_BINS x pi as packing.glsl's slice_bins
    takes it: the plane's normal cross(dir, v) = cos(a) cross(x, v) + sin(a) cross(y, v), floored at 1e-4."""
    a = np.array([0.0, -v[2], v[1]])
    b = np.array([v[2], 0.0, -v[0]])
    ang = (np.arange(SLICE_BINS) + 0.5) / SLICE_BINS * np.pi
    c, s = np.cos(ang), np.sin(ang)
    num = c * (a @ n) + s * (b @ n)
    den = c * c * (a @ a) + s * s * (b @ b) + 2 * c * s * (a @ b)
    return np.sqrt(np.maximum(n @ n - num * num / np.maximum(den, 1e-12), 1e-8))


def slice_angle(w: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(phi in [0, pi), its bin's |n_p|) at quantiles ``q`` in [0, 1) of the bins' piecewise-constant density
    ``w`` (packing.glsl: slice_angle): a slice there weighs |n_p(phi)| / that bin's |n_p| x their mean."""
    q = np.asarray(q, dtype=np.float64)
    cum = np.concatenate([[0.0], np.cumsum(w)])
    target = q[..., None] * cum[-1]
    bins = np.clip((target - cum[:-1]) / w, 0.0, 1.0).sum(-1)
    k = np.clip((target >= cum[:-1]).sum(-1) - 1, 0, SLICE_BINS - 1)
    return bins / SLICE_BINS * np.pi, w[k]


def hbao_mean_weight(n: np.ndarray, v: np.ndarray) -> float:
    """The mean of |n_p| over the screen directions by ao_hbao.frag's quadrature: the slice bins' mean (the
    SLICE_BINS azimuths (k + 0.5) / SLICE_BINS x pi; |n_p| repeats after pi)."""
    return float(slice_bins(n, v).mean())


GTAO_EDGE_FLOOR = 0.5  # ao_gtao.frag: EDGE_FLOOR


HBAO_THIN_GUESS = 0.125  # ao_hbao.frag: THIN_GUESS
HBAO_EDGE_SHARE = 0.5  # ao_hbao.frag: EDGE_SHARE


def hbao_weighed_distance(
    h: np.ndarray, ns: np.ndarray, s: np.ndarray, guess: float = HBAO_THIN_GUESS, edge: float = HBAO_EDGE_SHARE
) -> np.ndarray:
    """The distance hbao's attenuation weighs a sample at (ao_hbao.frag: weighed_distance): ``h`` the sample
    less p, ``ns`` its unit normal, ``s`` its camera-space point (the eye at the origin, looking down -z). Its
    depth offset times share x (1 + guess x share), the share falling with |ns.v_s|² from 1 (seen face-on, or
    p behind its plane) to ``edge`` (seen edge-on)."""
    share = packing.edge_on_share(ns, s, h, edge)
    scaled = np.concatenate([h[..., :2], (h[..., 2] * share * (1.0 + guess * share))[..., None]], axis=-1)
    return np.linalg.norm(scaled, axis=-1)


HBAO_BEHIND_R = 1.0  # ao_hbao.frag: BEHIND_R
GTAO_BEHIND_R = 0.5  # ao_gtao.frag: BEHIND_R
BEHIND_DEPTH = 0.25  # ao_hbao.frag, ao_gtao.frag: BEHIND_DEPTH


def behind_points(
    h: np.ndarray,
    s: np.ndarray,
    radius: float,
    behind_r: float = HBAO_BEHIND_R,
    behind_depth: float = BEHIND_DEPTH,
    orthographic: bool = False,
) -> np.ndarray:
    """The points, less p, that hbao and gtao raise a horizon with for the solid they guess behind a sample
    beyond R (ao_hbao.frag: raise_behind, ao_gtao.frag: behind_horizon): ``h`` the sample less p, ``s`` its
    camera-space point; packing.behind_span's span, its points evenly from t_in (excluded) to t_out; (0, 3)
    if none."""
    span = packing.behind_span(h, s, radius, behind_r, behind_depth, orthographic)
    if span is None:
        return np.zeros((0, 3))
    d, t_in, t_out = span
    t = t_in + (t_out - t_in) * np.arange(1, packing.BEHIND_POINTS + 1) / packing.BEHIND_POINTS
    return h[None, :] + t[:, None] * d[None, :]
