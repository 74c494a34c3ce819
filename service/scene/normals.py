"""Vertex normals for a triangle soup: flat, the file's own (patched where degenerate), and crease-angle
normals (weld by position, split at edges sharper than the crease angle, angle-weighted fan means)."""

from __future__ import annotations

import numba
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components


@numba.njit(nogil=True, cache=True)
def _face_cross(v: np.ndarray, f: np.ndarray, cross: np.ndarray, area2: np.ndarray) -> None:
    """Each face's (b - a) x (c - a) and its length, in one pass: the same operations in the same order as
    face_cross_numpy (its twin), which made 5 temporaries of (F, 3) (1.1M faces: 0.33 s)."""
    for i in range(len(f)):
        a, b, c = f[i, 0], f[i, 1], f[i, 2]
        ux, uy, uz = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
        wx, wy, wz = v[c, 0] - v[a, 0], v[c, 1] - v[a, 1], v[c, 2] - v[a, 2]
        x, y, z = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
        cross[i, 0], cross[i, 1], cross[i, 2] = x, y, z
        area2[i] = np.sqrt(x * x + y * y + z * z)


def face_cross_numpy(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The twin of _face_cross."""
    a = v[f[:, 0]]
    cross = np.cross(v[f[:, 1]] - a, v[f[:, 2]] - a)
    return cross, np.sqrt((cross * cross).sum(axis=1))


def _face_normals(v: np.ndarray, f: np.ndarray):
    """Unit face normals and doubled areas of the non-degenerate faces, plus the kept faces."""
    v, f = np.ascontiguousarray(v, dtype=np.float64), np.ascontiguousarray(f, dtype=np.int64)
    cross, area2 = np.empty((len(f), 3)), np.empty(len(f))
    _face_cross(v, f, cross, area2)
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


def _weld(v: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """(first, inverse, by_hash) of weld: by_hash False where a collision sent it to the row sort."""
    # sorting one 64-bit hash is several times faster than sorting 12-byte rows; collisions are
    # detected below and fall back to the exact (slow) row sort
    key, h = weld_hash(v)
    _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    if np.array_equal(key[first][inverse], key):
        return first, inverse, True
    rows = key.view(np.dtype((np.void, key.dtype.itemsize * 3))).ravel()
    _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
    return first, inverse.reshape(-1), False


def weld(v: np.ndarray, f: np.ndarray):
    """Merge vertices with bit-identical float32 positions (UV seams, STL triangle soup)."""
    first, inverse, _ = _weld(v)
    return v[first], inverse[f]


def crease_normals(v: np.ndarray, f: np.ndarray, crease_deg: float):
    """Crease-angle vertex normals: corners around a welded vertex share a normal when they are
    connected through edges whose dihedral angle is at most the crease angle.

    The corner grouping is compiled (_crease_groups; crease_normals_numpy is its twin, the tests hold it
    to it): on a 1.1M-triangle scan the twin spent most of its time in an argsort of 3.3M edge keys, a
    sparse graph and scipy's connected components (load_mesh of its PLY 3.80 -> 2.33 s)."""
    return crease_normals_welded(v, f, crease_deg)[:3]


def crease_normals_welded(v: np.ndarray, f: np.ndarray, crease_deg: float):
    """crease_normals, and its result welded as weld(vertices, faces) would weld it ((W,3) positions,
    (F,3) int64 faces: the same arrays), or None where the weld's hash collided (then weld sorts rows and
    numbers otherwise). The weld is the one it made first, kept for solid.find: welding the result again
    cost 0.15 s of a 1.1M-triangle PLY's 1.5 s load_mesh."""
    first, inverse, by_hash = _weld(v)
    pos, f = v[first], inverse[f]
    f, fn, area2 = _face_normals(pos, f)
    m = len(f)
    if m == 0:
        return pos[:0], pos[:0], f, None
    cos_limit = float(np.cos(np.radians(crease_deg)) - 1e-12)
    # One signature only (float64, int64, C order), the one warm_up compiles: another would compile at
    # request time, ~7 s on this machine.
    f64 = [np.ascontiguousarray(a, dtype=np.float64) for a in (pos, fn, area2)]
    labels, sums, last = _crease_groups(f64[0], np.ascontiguousarray(f, dtype=np.int64), f64[1], f64[2], cos_limit)
    verts, normals, faces = _group_normals(pos, f, fn, labels, sums, last)
    if not by_hash:
        return verts, normals, faces, None
    # Every output vertex is a copy of a welded one (a group lies in one vertex's fan), so welding the
    # output gives the welded vertices it uses, still in the hash's order, renumbered by rank.
    used = np.zeros(len(pos), dtype=bool)
    used[f.ravel()[last]] = True
    rank = np.cumsum(used) - 1
    return verts, normals, faces, (pos[used], rank[f])


def warm_up() -> None:
    """Compile (or load from Numba's on-disk cache: ~0.2 s) the corner grouping and the face normals, so that
    the process that parses uploads pays it at start, not in its first upload (a cold compile takes ~7 s)."""
    crease_normals(np.eye(3), np.array([[0, 1, 2]]), 60.0)


def _group_normals(pos: np.ndarray, f: np.ndarray, fn: np.ndarray, labels, sums, last):
    """Each group's unit normal (where its weighted sum cancels, the face normal of its last corner, as the
    twin takes) and vertex."""
    normals = _unit_or(sums, 0.0)
    zero = ~np.isfinite(normals).all(axis=1) | ((normals * normals).sum(axis=1) < 0.5)
    if zero.any():
        normals[zero] = fn[last[zero] // 3]
    return pos[f.ravel()[last]], normals, labels.astype(np.int64).reshape(len(f), 3)


@numba.njit(nogil=True, cache=True)
def _find(parent: np.ndarray, x: int) -> int:  # pragma: no cover - compiled
    while parent[x] != x:
        parent[x] = parent[parent[x]]  # path halving
        x = parent[x]
    return x


@numba.njit(nogil=True, cache=True)
def _crease_groups(
    pos: np.ndarray, f: np.ndarray, fn: np.ndarray, area2: np.ndarray, cos_limit: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # pragma: no cover - compiled; crease_normals_numpy is its twin
    """Corner groups of crease_normals: (labels (3m,) numbered by each group's first corner, as scipy's
    connected components number them; the groups' angle-weighted face-normal sums, added in corner order
    as bincount adds; each group's last corner).

    Vertex by vertex: a vertex's corners meet across an edge to another vertex w when both their faces hold
    w, and the number of its faces that hold w is the edge's face count. So the whole join is local to the
    vertex's fan (valence ~6), with no global edge sort (the twin's argsort of 3m keys) nor a union-find
    over all corners."""
    m = f.shape[0]
    nc = 3 * m
    nv = pos.shape[0]
    start = np.zeros(nv + 1, np.int64)  # the corners of each vertex, by a counting sort
    for c in range(nc):
        start[f[c // 3, c % 3] + 1] += 1
    for k in range(nv):
        start[k + 1] += start[k]
    fill = start[:-1].copy()
    fan = np.empty(nc, np.int64)
    ends = np.empty((nc, 2), np.int64)  # the other two vertices of the entry's face
    for c in range(nc):
        t, j = c // 3, c % 3
        v = f[t, j]
        x = fill[v]
        fill[v] += 1
        fan[x] = c
        ends[x, 0], ends[x, 1] = f[t, (j + 1) % 3], f[t, (j + 2) % 3]
    local = np.empty(nc, np.int64)  # a corner's group, first numbered by vertex and fan root
    parent = np.empty(0, np.int64)
    other = np.empty(0, np.int64)
    slot = np.empty(0, np.int64)
    groups = 0
    for v in range(nv):
        s, k = start[v], start[v + 1] - start[v]
        if parent.shape[0] < k:
            parent, other, slot = np.empty(2 * k, np.int64), np.empty(4 * k, np.int64), np.empty(4 * k, np.int64)
        for i in range(k):
            parent[i] = i
            other[2 * i], other[2 * i + 1] = ends[s + i, 0], ends[s + i, 1]
            slot[2 * i], slot[2 * i + 1] = i, i
        n = 2 * k  # the fan's (other vertex, corner) pairs, sorted by the other vertex
        if n <= 64:
            for x in range(1, n):
                w, i, y = other[x], slot[x], x - 1
                while y >= 0 and other[y] > w:
                    other[y + 1], slot[y + 1] = other[y], slot[y]
                    y -= 1
                other[y + 1], slot[y + 1] = w, i
        else:
            by = np.argsort(other[:n], kind="mergesort")
            other[:n], slot[:n] = other[:n][by], slot[:n][by]
        x = 0
        while x < n:
            y = x + 1
            while y < n and other[y] == other[x]:
                y += 1
            if y - x == 2:  # a manifold edge; boundary and non-manifold edges stay creases
                i1, i2 = slot[x], slot[x + 1]
                t1, t2 = fan[s + i1] // 3, fan[s + i2] // 3
                if fn[t1, 0] * fn[t2, 0] + fn[t1, 1] * fn[t2, 1] + fn[t1, 2] * fn[t2, 2] >= cos_limit:
                    r1, r2 = _find(parent, i1), _find(parent, i2)
                    parent[max(r1, r2)] = min(r1, r2)
            x = y
        for i in range(k):
            if _find(parent, i) == i:
                slot[i] = groups
                groups += 1
        for i in range(k):
            local[fan[s + i]] = slot[_find(parent, i)]
    labels = np.empty(nc, np.int64)  # numbered again by each group's first corner
    number = np.full(groups, -1, np.int64)
    groups = 0
    for c in range(nc):
        g = local[c]
        if number[g] < 0:
            number[g] = groups
            groups += 1
        labels[c] = number[g]
    sums = np.zeros((groups, 3))
    last = np.empty(groups, np.int64)
    for t in range(m):
        a, b, c = f[t, 0], f[t, 1], f[t, 2]
        # the edges out of corner 0 (d01), 1 (d12) and 2 (d20), as scalars: slicing rows allocates
        ux, uy, uz = pos[b, 0] - pos[a, 0], pos[b, 1] - pos[a, 1], pos[b, 2] - pos[a, 2]
        vx, vy, vz = pos[c, 0] - pos[b, 0], pos[c, 1] - pos[b, 1], pos[c, 2] - pos[b, 2]
        wx, wy, wz = pos[a, 0] - pos[c, 0], pos[a, 1] - pos[c, 1], pos[a, 2] - pos[c, 2]
        dots = (-(ux * wx + uy * wy + uz * wz), -(vx * ux + vy * uy + vz * uz), -(wx * vx + wy * vy + wz * vz))
        for k in range(3):
            w = np.arctan2(area2[t], dots[k])  # the corner's angle: |cross| is the doubled area at every corner
            g = labels[3 * t + k]
            for d in range(3):
                sums[g, d] += fn[t, d] * w
            last[g] = 3 * t + k
    return labels, sums, last


def crease_normals_numpy(v: np.ndarray, f: np.ndarray, crease_deg: float):
    """crease_normals in whole-array NumPy: its twin, which the tests hold it to."""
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
