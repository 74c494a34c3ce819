"""Vertex normals for a triangle soup: flat, the file's own (patched where degenerate), and crease-angle
normals (weld by position, split at edges sharper than the crease angle, angle-weighted fan means)."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


def _face_normals(v: np.ndarray, f: np.ndarray):
    """Unit face normals and doubled areas of the non-degenerate faces, plus the kept faces."""
    a = v[f[:, 0]]
    cross = np.cross(v[f[:, 1]] - a, v[f[:, 2]] - a)
    area2 = np.sqrt((cross * cross).sum(axis=1))
    keep = area2 > 0
    if not keep.all():
        f, cross, area2 = f[keep], cross[keep], area2[keep]
    return f, cross / area2[:, None], area2


def flat_normals(v: np.ndarray, f: np.ndarray):
    f, fn, _ = _face_normals(v, f)
    verts = v[f].reshape(-1, 3)
    return verts, np.repeat(fn, 3, axis=0), np.arange(len(verts), dtype=np.int64).reshape(-1, 3)


def own_normals(v: np.ndarray, f: np.ndarray, n: np.ndarray):
    f, fn, area2 = _face_normals(v, f)
    used, inverse = np.unique(f.ravel(), return_inverse=True)
    f = inverse.reshape(-1, 3)
    v, n = v[used], n[used]
    length = np.sqrt((n * n).sum(axis=1))
    good = np.isfinite(length) & (length > 1e-12)
    n = np.where(good[:, None], n / np.where(good, length, 1.0)[:, None], 0.0)
    if not good.all():
        # patch unusable file normals with area-weighted face normals around the vertex
        patch = _accumulate(len(v), f.ravel(), np.repeat(fn * area2[:, None], 3, axis=0))
        n[~good] = _unit_or(patch[~good], fn[0])
    return v, n, f


def _accumulate(size: int, index: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.stack([np.bincount(index, weights=values[:, k], minlength=size) for k in range(3)], axis=1)


def _unit_or(vec: np.ndarray, fallback) -> np.ndarray:
    length = np.sqrt((vec * vec).sum(axis=1))
    ok = length > 1e-300
    out = np.empty_like(vec)
    out[ok] = vec[ok] / length[ok, None]
    out[~ok] = fallback
    return out


def weld_hash(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float32 positions (-0.0 made 0.0) and a 64-bit hash of each: what weld groups by."""
    key = np.ascontiguousarray(v.astype(np.float32) + np.float32(0.0))  # -0.0 -> 0.0
    bits = key.view(np.uint32).astype(np.uint64)
    return key, (bits[:, 0] | (bits[:, 1] << np.uint64(32))) ^ (bits[:, 2] * np.uint64(0x9E3779B97F4A7C15))


def weld(v: np.ndarray, f: np.ndarray):
    """Merge vertices with bit-identical float32 positions (UV seams, STL triangle soup)."""
    # sorting one 64-bit hash is several times faster than sorting 12-byte rows; collisions are
    # detected below and fall back to the exact (slow) row sort
    key, h = weld_hash(v)
    _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    if not np.array_equal(key[first][inverse], key):
        rows = key.view(np.dtype((np.void, key.dtype.itemsize * 3))).ravel()
        _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
    return v[first], inverse[f]


def crease_normals(v: np.ndarray, f: np.ndarray, crease_deg: float):
    """Crease-angle vertex normals: corners around a welded vertex share a normal when they are
    connected through edges whose dihedral angle is at most the crease angle."""
    pos, f = weld(v, f)
    f, fn, area2 = _face_normals(pos, f)
    m = len(f)
    if m == 0:
        return pos[:0], pos[:0], f
    nc = 3 * m
    corner_v = f.ravel()
    # corner angles (weights): angle between the two edges leaving the corner
    p0, p1, p2 = pos[f[:, 0]], pos[f[:, 1]], pos[f[:, 2]]
    d01, d12, d20 = p1 - p0, p2 - p1, p0 - p2
    dots = -np.stack(
        [np.einsum("ij,ij->i", d01, d20), np.einsum("ij,ij->i", d12, d01), np.einsum("ij,ij->i", d20, d12)],
        axis=1,
    )
    weight = np.arctan2(area2[:, None], dots).ravel()  # |cross| = doubled area at every corner
    # edge e = corner e -> next corner of the same face
    corner_next = (3 * (np.arange(nc) // 3) + (np.arange(nc) + 1) % 3).astype(np.int64)
    a, b = corner_v, corner_v[corner_next]
    key = np.minimum(a, b) * np.int64(len(pos)) + np.maximum(a, b)
    order = np.argsort(key)
    ks = key[order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    counts = np.diff(np.r_[starts, nc])
    pairs = starts[counts == 2]  # manifold edges; boundary and non-manifold edges stay creases
    e1, e2 = order[pairs], order[pairs + 1]
    cos_limit = np.cos(np.radians(crease_deg)) - 1e-12
    smooth = np.einsum("ij,ij->i", fn[e1 // 3], fn[e2 // 3]) >= cos_limit
    e1, e2 = e1[smooth], e2[smooth]
    same_dir = a[e1] == a[e2]  # inconsistent winding between the two faces
    rows = np.r_[e1, corner_next[e1]]
    cols = np.r_[np.where(same_dir, e2, corner_next[e2]), np.where(same_dir, corner_next[e2], e2)]

    graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(nc, nc)).tocsr()
    ncomp, labels = connected_components(graph, directed=False)
    face_of_corner = np.repeat(np.arange(m), 3)
    sums = _accumulate(ncomp, labels, fn[face_of_corner] * weight[:, None])
    first = np.empty(ncomp, dtype=np.int64)
    first[labels] = np.arange(nc)  # some corner of each component: all sit on the same vertex
    normals = _unit_or(sums, 0.0)
    zero = ~np.isfinite(normals).all(axis=1) | ((normals * normals).sum(axis=1) < 0.5)
    if zero.any():
        normals[zero] = fn[face_of_corner[first[zero]]]
    return pos[corner_v[first]], normals, labels.astype(np.int64).reshape(m, 3)
