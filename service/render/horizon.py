"""NumPy twins of the horizon methods' per-direction AO measure (shaders/ao_gtao.frag, ao_hbao.frag).

Both march screen-space lines from the pixel: planes through the eye, so slices about the view vector v,
not about the normal n. In such a slice, with theta the angle from v and gamma the angle of the normal
projected into the slice (length |n_p|), the cosine-weighted measure of the arc from v to theta = h is
:func:`slice_arc` (Jimenez et al. 2016); the tangent line lies at gamma +- pi/2, and a horizon e above it
leaves the arc up to gamma + pi/2 - e visible. hbao accumulates its horizon as sin² of the elevation (with
HBAO's falloff) and carries it into this measure per direction (:func:`hbao_visible`); treating the
direction as an azimuth about n instead (visible fraction 1 - sin²e) is exact only where v = n.
tests/unit/test_horizon_measure.py checks both against quadrature and a ray-cast wedge.
"""

from __future__ import annotations

import numpy as np


def slice_arc(h: np.ndarray | float, gamma: np.ndarray | float) -> np.ndarray:
    """The measure of the arc between v and theta = h, |∫_0^h cos(theta - gamma) |sin theta| dtheta| =
    (cos gamma + 2 h sin gamma - cos(2h - gamma)) / 4, for h of either sign (ao_gtao.frag's a(h),
    ao_hbao.frag's half_slice)."""
    h = np.asarray(h, dtype=np.float64)
    return (np.cos(gamma) + 2.0 * h * np.sin(gamma) - np.cos(2.0 * h - gamma)) / 4.0


def hbao_visible(sin2_e: np.ndarray | float, gamma: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """One march direction's (visible, open) arcs for the horizon elevation e above the tangent line on its
    side, given as sin²e, gamma towards the march's side: slice_arc(gamma + pi/2 - e), slice_arc(gamma + pi/2).
    AO = sum |n_p| visible / sum |n_p| open over the directions (ao_hbao.frag)."""
    e = np.arcsin(np.sqrt(np.clip(np.asarray(sin2_e, dtype=np.float64), 0.0, 1.0)))
    tangent = np.asarray(gamma, dtype=np.float64) + np.pi / 2
    return slice_arc(np.maximum(tangent - e, 0.0), gamma), slice_arc(tangent, gamma)
