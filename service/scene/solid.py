"""Which meshes bound solids: a closed surface, wound consistently, is seen only from outside when the camera
is outside it, so its back faces are always hidden behind its front faces and the G-buffer may cull them
(service/render/pipeline.py). On llvmpipe that halves the triangles a dense mesh sends down the rasteriser:
the 69k-triangle bunny's G-buffer at 512² took 78 ms with every face drawn and 30 ms with back faces culled
(AMD EPYC, one llvmpipe thread, best of 7).

Winding is not trusted blindly (inverted and mixed meshes are common): a mesh counts as a solid only when
every edge, with coincident vertices welded (crease normals split them), is shared by exactly two faces that
run it in opposite directions, and every connected piece encloses a volume of the same sign.

An open mesh (the Stanford bunny: five small holes in its base) is a solid too when caps close its holes:
each rim (a loop of edges only one face runs) is ear-clipped seen along its area vector, and the mesh with
its caps must pass the same test. The caps are never drawn into the G-buffer; they only tell when culling may
have been wrong. With the rays starting outside the closed volume (GpuMesh.culled_faces checks the caps'
corners too), a view ray whose nearest surface is a back face of the mesh must have entered the volume
through a cap nearer than that face, so nearer than the culled picture's depth at that pixel. So the
G-buffer and the peels draw culled, then the caps in an occlusion query (GpuMesh.caps_seen); where a cap
fragment passes, the culled faces are drawn too within the caps' box on screen (GpuMesh.draw_rest). The
bunny from above or the front: no cap shows and the G-buffer is 1.6-1.8x faster; from below the query fires
and the G-buffer costs what every face did (bench/culling.py).

That needs each piece with its caps embedded (its winding number 0 outside, 1 inside): a rim must be a
simple polygon seen along its area vector (then the ears, all wound the cap's way, cover it once: the cap is
a graph over that plane), and no edge of the piece or diagonal of its caps may cross a cap, nor a cap's
diagonal a face of the piece (another piece may: the argument is per piece). Coplanar touches are not seen
(a mesh lying on its own hole is z-fighting anyway)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from service.scene.normals import weld

# A piece whose signed volume is below this fraction of its bounding box's is flat or folded onto itself
# (a doubled sheet is closed by the edge test): no inside to trust.
MIN_VOLUME_FRACTION = 1e-9
# The crossing test of the caps against the mesh checks segment and triangle pairs whose boxes meet; past
# this many a mesh stays open (a hole as wide as the mesh: most views would see through it anyway).
MAX_CAP_PAIRS = 2_000_000
# Rims longer than this stay open: the simple-polygon test and ear clipping are quadratic and more (a
# 1,596-edge rim took 0.6 s); the bunny's longest rim is 80 edges (13 ms for its five).
MAX_CAP_LOOP = 256


@dataclass(frozen=True)
class Solid:
    """What the G-buffer needs to cull a mesh's back faces: the first ``faces`` faces close solids wound
    ``winding`` (+1 counter-clockwise seen from outside, -1 clockwise; 0: not solids), and the bounds of each
    closed piece ((P,2,3) min/max) and which piece each vertex belongs to ((V,), -1: none), to tell when the
    camera may be inside one."""

    winding: int = 0
    faces: int = 0
    bounds: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 3)))
    vertex_piece: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int32))
    # The triangles that close an open mesh's holes ((C,3,3) float32 world positions, the mesh's own for
    # the loop's corners) and the piece each closes ((C,)): empty for a closed mesh.
    caps: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3), dtype=np.float32))
    cap_piece: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int32))

    @property
    def capped(self) -> bool:
        """An open mesh closed by caps: a culled layer is exact only when no cap shows (GpuMesh.caps_seen)."""
        return len(self.caps) > 0


NOT_SOLID = Solid()


def find(vertices: np.ndarray, faces: np.ndarray, welded: tuple[np.ndarray, np.ndarray] | None = None) -> Solid:
    """The mesh as solids: every edge, with coincident vertices welded (crease normals split them), shared
    by exactly two faces that run it in opposite directions once its holes are capped (Solid.caps), and every
    connected piece enclosing a volume of the same sign; otherwise NOT_SOLID (non-manifold, mixed winding, a
    hole that cannot be capped, pieces wound both ways, no volume). 0.16 s for the open bunny (69k faces)."""
    if len(faces) < 4:
        return NOT_SOLID
    v = np.asarray(vertices, dtype=np.float64)
    fi = np.asarray(faces, dtype=np.int64)
    # (given: weld(v, fi), as normals.crease_normals_welded kept it)
    pos, f = welded if welded is not None else weld(v, fi)
    if np.any((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])):
        return NOT_SOLID
    mesh_faces = len(f)
    a = f.reshape(-1)
    b = np.roll(f, -1, axis=1).reshape(-1)
    n = len(pos)
    forward, backward = np.sort(a * n + b), np.sort(b * n + a)
    if np.any(forward[1:] == forward[:-1]):
        return NOT_SOLID  # a directed edge twice: non-manifold, or two faces wound against each other
    loops = None
    if not np.array_equal(forward, backward):
        rim = _missing(backward, forward)  # b -> a whose a -> b no face runs
        loops = _loops(rim % n, rim // n)
        if loops is None or max(len(loop) for loop in loops) > MAX_CAP_LOOP:
            # no cap for this hole (_cap), known before the pieces: a 1.1M-triangle scan whose rims are
            # too long to cap took 1.3 s to say so, 0.25 of it in the connected components below
            return NOT_SOLID
    # Connected pieces (a cap joins only vertices of its own rim: the same pieces with caps).
    graph = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    if loops is not None:
        capped = _caps(pos, f, labels, loops)
        if capped is None:
            return NOT_SOLID  # a hole that cannot be capped
        f = capped
        a = f.reshape(-1)
        b = np.roll(f, -1, axis=1).reshape(-1)
        # Mesh and caps: every edge run both ways (by construction; checked, as the argument needs it).
        if not np.array_equal(np.sort(a * n + b), np.sort(b * n + a)):
            return NOT_SOLID
    piece = labels[f[:, 0]]
    corners = pos[f]  # (F+C,3,3): the mesh's faces, then the caps
    p0, p1, p2 = corners[:, 0], corners[:, 1], corners[:, 2]
    origin = np.zeros((count, 3))
    origin[piece] = p0
    o = origin[piece]
    vol = np.einsum("ij,ij->i", p0 - o, np.cross(p1 - o, p2 - o))
    volumes = np.bincount(piece, weights=vol, minlength=count)
    extent = np.ptp(pos, axis=0)
    least = MIN_VOLUME_FRACTION * 6.0 * float(np.prod(np.maximum(extent, 1e-30)))
    used = np.bincount(piece, minlength=count) > 0
    volumes = volumes[used]
    if np.all(volumes > least):
        w = 1
    elif np.all(volumes < -least):
        w = -1
    else:
        return NOT_SOLID
    lo = np.full((count, 3), np.inf)
    hi = np.full((count, 3), -np.inf)
    np.minimum.at(lo, piece, corners.min(axis=1))
    np.maximum.at(hi, piece, corners.max(axis=1))
    bounds = np.stack([lo[used], hi[used]], axis=1)
    renumber = np.cumsum(used) - 1
    vertex_piece = np.full(len(v), -1, dtype=np.int32)
    vertex_piece[fi.reshape(-1)] = np.repeat(renumber[piece[:mesh_faces]], 3)
    caps = corners[mesh_faces:].astype(np.float32)
    cap_piece = renumber[piece[mesh_faces:]].astype(np.int32)
    for arr in (bounds, vertex_piece, caps, cap_piece):
        arr.setflags(write=False)
    return Solid(w, len(faces), bounds, vertex_piece, caps, cap_piece)


def find_reordered(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, Solid]:
    """For a mesh whose face order is free (a level of detail: nothing maps its faces back): its faces with
    every face whose reverse is also a face (a fin folded back on itself: the decimated bunny at 1/4 of its
    triangles has one such pair, and no solid without it) moved last, and the solids the others close
    (Solid.faces counts those). The fins are drawn with every face; the rest is culled as any solid."""
    closed = find(vertices, faces)
    if closed.winding:
        return faces, closed
    _, f = weld(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64))
    n = int(f.max()) + 1 if len(f) else 0
    lo, hi = f.min(axis=1), f.max(axis=1)
    mid = f.sum(axis=1) - lo - hi
    key = (lo * n + mid) * n + hi  # the corners as a set (a face and its reverse share it)
    order = np.argsort(key, kind="stable")
    same = np.flatnonzero(key[order][1:] == key[order][:-1])
    if not len(same):
        return faces, closed
    fin = np.zeros(len(f), dtype=bool)
    fin[order[same]] = fin[order[same + 1]] = True
    rest = find(vertices, faces[~fin])
    if not rest.winding:
        return faces, closed
    return np.concatenate([faces[~fin], faces[fin]]), rest


def _member(x: np.ndarray, of: np.ndarray) -> np.ndarray:
    """np.isin for int64 keys by one sort (numpy's hashing isin took 0.1 s of the bunny's 0.2)."""
    ref = np.sort(of)
    at = np.minimum(np.searchsorted(ref, x), len(ref) - 1)
    return ref[at] == x


def _loops(a: np.ndarray, b: np.ndarray) -> list[np.ndarray] | None:
    """The rim edges a[i] -> b[i] chained into loops (vertex lists in the edges' direction); None when a
    vertex starts or ends more than one rim edge (two holes meeting at a corner: no simple loop)."""
    if len(np.unique(a)) != len(a) or len(np.unique(b)) != len(b):
        return None
    nxt = dict(zip(a.tolist(), b.tolist(), strict=True))
    loops, seen = [], set()
    for start in a.tolist():
        if start in seen:
            continue
        loop, at = [], start
        while at not in seen:
            seen.add(at)
            loop.append(at)
            at = nxt.get(at, -1)
            if at < 0:
                return None  # the rim ends (it cannot: every rim vertex ends an edge too)
        if at != start:
            return None
        loops.append(np.array(loop, dtype=np.int64))
    return loops


@numba.njit(nogil=True, cache=True)
def _missing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The values of sorted ``a`` that sorted ``b`` lacks, in order, by one merge of the two: what
    np.setdiff1d(a, b, assume_unique=True) gives (the twin in the tests), which took 0.24 s for the 3.3M
    edge keys of a 1.1M-triangle scan."""
    out = np.empty(len(a), dtype=a.dtype)
    k = j = 0
    for i in range(len(a)):
        x = a[i]
        while j < len(b) and b[j] < x:
            j += 1
        if j == len(b) or b[j] != x:
            out[k] = x
            k += 1
    return out[:k]


def warm_up() -> None:
    """Compile (or load from Numba's cache) the rim's merge at start, not in the first open mesh's upload."""
    _missing(np.arange(3, dtype=np.int64), np.arange(2, dtype=np.int64))


def _caps(pos: np.ndarray, f: np.ndarray, labels: np.ndarray, loops: list[np.ndarray]) -> np.ndarray | None:
    """The welded mesh's faces with a cap appended for each rim loop (_loops), wound against the rim so
    every edge pairs; None when a cap is not embedded (module docstring). ``labels``: each vertex's
    connected piece."""
    caps = []
    for loop in loops:
        cap = _cap(pos, loop[::-1])  # the cap runs the rim backwards, as the face across it would
        if cap is None:
            return None
        caps.append(cap)
    if _caps_cross(pos, f, labels, caps):
        return None
    return np.concatenate([f, *caps])


def _cap(pos: np.ndarray, loop: np.ndarray) -> np.ndarray | None:
    """Triangles (K-2,3) closing ``loop`` (vertex indices, wound as the cap faces): ear clipping of the loop
    seen along its area vector, where it must be a simple polygon; every ear is then wound the cap's way and
    together they cover the polygon once, so the cap is a graph over that plane (embedded). None when the
    loop folds over itself seen so, or is longer than MAX_CAP_LOOP."""
    if len(loop) > MAX_CAP_LOOP:
        return None
    p = pos[loop]
    axis = np.cross(p, np.roll(p, -1, axis=0)).sum(axis=0)  # Newell: twice the area vector
    size = float(np.linalg.norm(axis))
    if size == 0.0:
        return None
    axis /= size
    e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    xy = np.stack([p @ e1, p @ e2], axis=1)  # counter-clockwise: e1 x e2 = axis
    if not _simple(xy):
        return None
    live = list(range(len(loop)))
    tris = []
    while len(live) > 3:
        m = len(live)
        for j in range(m):
            i0, i1, i2 = live[j - 1], live[j], live[(j + 1) % m]
            if _cross2(xy[i0], xy[i1], xy[i2]) <= 0:
                continue  # a reflex or flat corner: not an ear
            others = np.array([k for k in live if k not in (i0, i1, i2)])
            if len(others) and _inside(xy[others], xy[i0], xy[i1], xy[i2]).any():
                continue
            tris.append((i0, i1, i2))
            del live[j]
            break
        else:
            return None  # no ear (rounding on a nearly flat rim): leave the mesh open
    if _cross2(xy[live[0]], xy[live[1]], xy[live[2]]) <= 0:
        return None
    tris.append(tuple(live))
    return loop[np.array(tris)]


def _cross2(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


def _inside(pts: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Which points lie in or on the counter-clockwise triangle a b c."""

    def side(p: np.ndarray, q: np.ndarray) -> np.ndarray:
        return (q[0] - p[0]) * (pts[:, 1] - p[1]) - (q[1] - p[1]) * (pts[:, 0] - p[0])

    return (side(a, b) >= 0) & (side(b, c) >= 0) & (side(c, a) >= 0)


def _simple(xy: np.ndarray) -> bool:
    """Whether the closed polygon ``xy`` (K,2) has no two edges that meet, other than neighbours at their
    shared corner (a touch counts as a meeting)."""
    k = len(xy)
    p, q = xy, np.roll(xy, -1, axis=0)
    i, j = np.triu_indices(k, 2)
    keep = ~((i == 0) & (j == k - 1))  # the last edge and the first are neighbours
    i, j = i[keep], j[keep]

    def orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
        return np.sign((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))

    d1, d2 = orient(p[i], q[i], p[j]), orient(p[i], q[i], q[j])
    d3, d4 = orient(p[j], q[j], p[i]), orient(p[j], q[j], q[i])
    # Meeting: each edge's ends on both sides of (or on) the other's line, and, when all four are on one
    # line, overlapping boxes.
    cross = (d1 * d2 <= 0) & (d3 * d4 <= 0)
    flat = (d1 == 0) & (d2 == 0)
    lo_i, hi_i = np.minimum(p[i], q[i]), np.maximum(p[i], q[i])
    lo_j, hi_j = np.minimum(p[j], q[j]), np.maximum(p[j], q[j])
    boxes = np.all((lo_i <= hi_j) & (lo_j <= hi_i), axis=1)
    return not np.any(cross & (~flat | boxes))


def _caps_cross(pos: np.ndarray, f: np.ndarray, label: np.ndarray, caps: list[np.ndarray]) -> bool:
    """Whether, within a connected piece (another piece's faces may cross a cap: the winding argument is
    per piece), a mesh edge or a cap's diagonal crosses a cap, or a diagonal a mesh face, away from shared
    corners (segment and triangle pairs whose boxes meet; two triangles that meet beyond a shared corner
    cross each other's edges there, so edge tests find every meeting but a coplanar one). True also when
    there are too many pairs to check (MAX_CAP_PAIRS)."""
    n = len(pos)
    # Only faces that meet the box of all caps (the bunny's: a slab under its base) are looked at again.
    box_lo, box_hi = pos[np.concatenate(caps)].min(axis=(0, 1)), pos[np.concatenate(caps)].max(axis=(0, 1))
    corners = pos[f]
    near = np.flatnonzero(_meets(corners.min(axis=1), corners.max(axis=1), box_lo, box_hi))
    f = f[near]
    face_label = label[f[:, 0]]
    tri_lo, tri_hi = pos[f].min(axis=1), pos[f].max(axis=1)

    def edges(tri: np.ndarray) -> np.ndarray:
        e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
        keys = np.sort(e[:, 0] * n + e[:, 1])
        return keys[np.r_[True, keys[1:] != keys[:-1]]]

    mesh_keys = edges(f)
    diagonals = []  # per cap: its edges that are no mesh edge, as (D,2) vertex pairs
    for cap in caps:
        k = edges(cap)
        k = k[~_member(k, mesh_keys)]
        diagonals.append(np.stack([k // n, k % n], axis=1))
    cap_label = [int(label[cap[0, 0]]) for cap in caps]
    pairs_seg, pairs_tri = [], []
    for cap, own, piece in zip(caps, diagonals, cap_label, strict=True):
        cap_lo, cap_hi = pos[cap].min(axis=1), pos[cap].max(axis=1)
        lo, hi = cap_lo.min(axis=0), cap_hi.max(axis=0)
        tris = np.flatnonzero((face_label == piece) & _meets(tri_lo, tri_hi, lo, hi))
        segs = np.concatenate(
            [np.stack([k // n, k % n], axis=1) for k in [edges(f[tris])]]
            + [d for d, p in zip(diagonals, cap_label, strict=True) if p == piece]
        )
        ends = pos[segs]
        seg_lo, seg_hi = ends.min(axis=1), ends.max(axis=1)
        if len(segs) * len(cap) + len(tris) * len(own) > MAX_CAP_PAIRS:
            return True
        # Segments near the cap against its triangles; its diagonals against the piece's faces near it;
        # by box first.
        si, ci = np.nonzero(_meets(seg_lo[:, None], seg_hi[:, None], cap_lo[None], cap_hi[None]))
        pairs_seg.append(segs[si])
        pairs_tri.append(cap[ci])
        ends = pos[own]
        ti, di = np.nonzero(
            _meets(tri_lo[tris, None], tri_hi[tris, None], ends.min(axis=1)[None], ends.max(axis=1)[None])
        )
        pairs_seg.append(own[di])
        pairs_tri.append(f[tris[ti]])
    s, t = np.concatenate(pairs_seg), np.concatenate(pairs_tri)
    shared = (s[:, :1] == t).any(axis=1) | (s[:, 1:] == t).any(axis=1)
    s, t = s[~shared], t[~shared]
    return bool(_segments_cross(pos[s[:, 0]], pos[s[:, 1]], pos[t[:, 0]], pos[t[:, 1]], pos[t[:, 2]]).any())


def _meets(lo: np.ndarray, hi: np.ndarray, lo2: np.ndarray, hi2: np.ndarray) -> np.ndarray:
    """Whether boxes [lo, hi] and [lo2, hi2] meet (broadcast; xyz last)."""
    m = (lo[..., 0] <= hi2[..., 0]) & (hi[..., 0] >= lo2[..., 0])
    m &= (lo[..., 1] <= hi2[..., 1]) & (hi[..., 1] >= lo2[..., 1])
    return m & (lo[..., 2] <= hi2[..., 2]) & (hi[..., 2] >= lo2[..., 2])


def _segments_cross(p, q, t0, t1, t2) -> np.ndarray:
    """Per pair, whether segment p-q meets triangle t0 t1 t2 (Moller-Trumbore; a touch counts, a segment
    parallel to the triangle's plane does not)."""
    d, e1, e2 = q - p, t1 - t0, t2 - t0
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    scale = np.linalg.norm(d, axis=1) * np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
    ok = np.abs(det) > 1e-12 * scale
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p - t0
    u = np.einsum("ij,ij->i", s, h) * inv
    c = np.cross(s, e1)
    v = np.einsum("ij,ij->i", d, c) * inv
    t = np.einsum("ij,ij->i", e2, c) * inv
    tol = 1e-9
    return ok & (u >= -tol) & (v >= -tol) & (u + v <= 1 + tol) & (t >= -tol) & (t <= 1 + tol)
