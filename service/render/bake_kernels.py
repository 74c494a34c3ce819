"""The per-vertex bake's preparation loops (service/render/bake.py), compiled with Numba, each beside its NumPy
twin that the tests hold it to, bit for bit.

Why compiled: before any ray, the bunny's per-vertex bake spent 105-150 ms in NumPy (2-core EPYC) finding its
AO points (two ``np.unique`` sorts, of 35,947 positions and of 208,353 corners), its corner angles (F x 3 x 3
gathers, three ``cross`` and ``norm`` passes: 45-60 ms) and its mean corner normals (three ``bincount``
passes). One pass each here (about 10 ms in all); the results are the twins' to the bit (the same float64
operations in the same order, no fastmath), so AO values do not move.
"""

from __future__ import annotations

import numba
import numpy as np

_U64 = np.uint64


# --------------------------------------------------------------------------------------------------
# unique keys: np.unique(keys, return_index=True, return_inverse=True)
# --------------------------------------------------------------------------------------------------


@numba.njit(nogil=True, cache=True)
def _distinct(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - compiled
    """First index of each distinct key in order of first appearance, and each key's slot in that list
    (open addressing, the table at least twice the keys)."""
    n = keys.shape[0]
    size = 1
    while size < 2 * n:
        size *= 2
    mask = _U64(size - 1)
    table = np.full(size, -1, np.int64)
    first = np.empty(n, np.int64)
    slot_of = np.empty(n, np.int64)
    count = 0
    for i in range(n):
        k = keys[i]
        h = k ^ (k >> _U64(29))
        h = h * _U64(0xBF58476D1CE4E5B9)
        j = (h ^ (h >> _U64(32))) & mask
        while True:
            t = table[j]
            if t < 0:
                table[j] = count
                first[count] = i
                slot_of[i] = count
                count += 1
                break
            if keys[first[t]] == k:
                slot_of[i] = t
                break
            j = (j + _U64(1)) & mask
    return first[:count], slot_of


def unique_first(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first, inverse) of ``np.unique(keys, return_index=True, return_inverse=True)`` for a (N,) uint64 array:
    the distinct keys ascending, ``first`` the index of each one's first occurrence, ``inverse`` each key's
    rank. A hash table finds the distinct keys in one pass; only they are sorted (the bunny's corners: 208,353
    keys, 36,022 distinct)."""
    keys = np.ascontiguousarray(keys, dtype=np.uint64)
    if len(keys) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    first, slot = _distinct(keys)
    order = np.argsort(keys[first])
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    return first[order], rank[slot]


@numba.njit(nogil=True, cache=True)
def rows_agree(first: np.ndarray, inverse: np.ndarray, rows: np.ndarray) -> bool:  # pragma: no cover - compiled
    """Whether every row i of (N, k) ``rows`` equals the row its key's first occurrence holds (rows[first[
    inverse[i]]]): false only when two different rows shared a hash key."""
    for i in range(rows.shape[0]):
        j = first[inverse[i]]
        for k in range(rows.shape[1]):
            if rows[i, k] != rows[j, k]:
                return False
    return True


def rows_agree_numpy(first: np.ndarray, inverse: np.ndarray, rows: np.ndarray) -> bool:
    """NumPy twin of :func:`rows_agree`."""
    return bool(np.array_equal(rows[first][inverse], rows))


def unique_first_numpy(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """NumPy twin of :func:`unique_first`."""
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1)


# --------------------------------------------------------------------------------------------------
# corner angles and the mean normal at each welded position
# --------------------------------------------------------------------------------------------------


@numba.njit(nogil=True, cache=True)
def corner_angles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """(F, 3) interior angle at each face corner: atan2(|a x b|, a . b) of the two edges leaving it."""
    out = np.empty(faces.shape, np.float64)
    for i in range(faces.shape[0]):
        for k in range(3):
            p = faces[i, k]
            q = faces[i, (k + 1) % 3]
            r = faces[i, (k + 2) % 3]
            a0 = vertices[q, 0] - vertices[p, 0]
            a1 = vertices[q, 1] - vertices[p, 1]
            a2 = vertices[q, 2] - vertices[p, 2]
            b0 = vertices[r, 0] - vertices[p, 0]
            b1 = vertices[r, 1] - vertices[p, 1]
            b2 = vertices[r, 2] - vertices[p, 2]
            c0 = a1 * b2 - a2 * b1
            c1 = a2 * b0 - a0 * b2
            c2 = a0 * b1 - a1 * b0
            s = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
            # NumPy's sum starts from +0.0: a degenerate corner's -0.0 dot product reads +0.0 (angle 0, not pi)
            out[i, k] = np.arctan2(s, 0.0 + a0 * b0 + a1 * b1 + a2 * b2)
    return out


def corner_angles_numpy(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """NumPy twin of :func:`corner_angles`."""
    p = vertices[faces]
    out = np.empty(faces.shape, dtype=np.float64)
    for k in range(3):
        a = p[:, (k + 1) % 3] - p[:, k]
        b = p[:, (k + 2) % 3] - p[:, k]
        out[:, k] = np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(axis=1))
    return out


@numba.njit(nogil=True, cache=True)
def mean_normals(
    welded: np.ndarray, n_welded: int, angles: np.ndarray, normals: np.ndarray
) -> np.ndarray:  # pragma: no cover - compiled
    """(C, 3): at each corner c (welded position welded[c], corner angle angles[c], unit normal normals[c]),
    the unit angle-weighted mean of every corner normal at its welded position; its own normal where that mean
    vanishes (|mean| <= 1e-9)."""
    c = welded.shape[0]
    sums = np.zeros((n_welded, 3), np.float64)
    for i in range(c):
        w = welded[i]
        for k in range(3):
            sums[w, k] += angles[i] * normals[i, k]
    out = np.empty((c, 3), np.float64)
    for i in range(c):
        w = welded[i]
        x, y, z = sums[w, 0], sums[w, 1], sums[w, 2]
        length = np.sqrt(x * x + y * y + z * z)
        if length > 1e-9:
            d = max(length, 1e-300)
            out[i, 0], out[i, 1], out[i, 2] = x / d, y / d, z / d
        else:
            out[i, 0], out[i, 1], out[i, 2] = normals[i, 0], normals[i, 1], normals[i, 2]
    return out


def mean_normals_numpy(welded: np.ndarray, n_welded: int, angles: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """NumPy twin of :func:`mean_normals`."""
    weights = angles.reshape(-1, 1) * normals
    sums = np.stack([np.bincount(welded, weights=weights[:, k], minlength=n_welded) for k in range(3)], axis=1)
    mean = sums[welded]
    length = np.linalg.norm(mean, axis=1, keepdims=True)
    return np.where(length > 1e-9, mean / np.maximum(length, 1e-300), normals)


# --------------------------------------------------------------------------------------------------
# a tracing order
# --------------------------------------------------------------------------------------------------


@numba.njit(nogil=True, cache=True)
def _spread10(x: np.uint64) -> np.uint64:  # pragma: no cover - compiled
    """The low 10 bits of x spread to every third bit (a Morton code's one axis)."""
    x = (x | (x << _U64(16))) & _U64(0x030000FF)
    x = (x | (x << _U64(8))) & _U64(0x0300F00F)
    x = (x | (x << _U64(4))) & _U64(0x030C30C3)
    return (x | (x << _U64(2))) & _U64(0x09249249)


@numba.njit(nogil=True, cache=True)
def morton_codes(points: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """(N,) uint64 Morton codes of (N, 3) points on a 1024³ grid over their bounding box (cube of its longest
    side): the cell of an axis is min(1023, (p - lo) * 1023 / extent)."""
    n = points.shape[0]
    lo = np.empty(3)
    hi = np.empty(3)
    for k in range(3):
        lo[k] = hi[k] = points[0, k] if n else 0.0
    for i in range(n):
        for k in range(3):
            lo[k] = min(lo[k], points[i, k])
            hi[k] = max(hi[k], points[i, k])
    extent = max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])
    scale = 1023.0 / extent if extent > 0 else 0.0
    out = np.empty(n, np.uint64)
    for i in range(n):
        code = _U64(0)
        for k in range(3):
            q = (points[i, k] - lo[k]) * scale
            code |= _spread10(_U64(min(max(q, 0.0), 1023.0))) << _U64(k)
        out[i] = code
    return out


def morton_codes_numpy(points: np.ndarray) -> np.ndarray:
    """NumPy twin of :func:`morton_codes`."""
    if len(points) == 0:
        return np.zeros(0, np.uint64)
    lo = points.min(axis=0)
    extent = float((points.max(axis=0) - lo).max())
    scale = 1023.0 / extent if extent > 0 else 0.0
    q = np.clip((points - lo) * scale, 0.0, 1023.0).astype(np.uint64)
    code = np.zeros(len(points), np.uint64)
    for k in range(3):
        x = q[:, k]
        x = (x | (x << _U64(16))) & _U64(0x030000FF)
        x = (x | (x << _U64(8))) & _U64(0x0300F00F)
        x = (x | (x << _U64(4))) & _U64(0x030C30C3)
        code |= ((x | (x << _U64(2))) & _U64(0x09249249)) << _U64(k)
    return code


def morton_order(points: np.ndarray) -> np.ndarray:
    """A permutation putting (N, 3) points in Morton (Z-curve) order on a 1024³ grid over their bounding box
    (ties in any order: AO values never depend on the order points are traced in). Neighbouring points' rays
    walk the same BVH nodes: tracing the bunny's AO points in this order instead of hash order took 0.30 s
    instead of 0.37 s (2 threads, 2.3 M rays)."""
    return np.argsort(morton_codes(np.ascontiguousarray(points, dtype=np.float64)))


def warm_up() -> None:
    """Compile (or load from Numba's cache) the loops for the types bake.py passes."""
    v = np.float64([[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    f = np.int64([[0, 1, 2]])
    first, inverse = unique_first(np.uint64([3, 1, 3]))
    rows_agree(first, inverse, np.zeros((3, 3), np.uint64))
    rows_agree(first, inverse, np.zeros((3, 3), np.uint32))
    morton_order(v)
    angles = corner_angles(v, f)
    mean_normals(np.int64([0, 1, 2]), 3, angles.reshape(-1), np.tile([0.0, 0.0, 1.0], (3, 1)))
