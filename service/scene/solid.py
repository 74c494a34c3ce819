"""Which meshes bound solids: a closed surface, wound consistently, is seen only from outside when the camera
is outside it, so its back faces are always hidden behind its front faces and the G-buffer may cull them
(service/render/pipeline.py). On llvmpipe that halves the triangles a dense mesh sends down the rasteriser:
the 69k-triangle bunny's G-buffer at 512² took 78 ms with every face drawn and 30 ms with back faces culled
(AMD EPYC, one llvmpipe thread, best of 7).

Winding is not trusted blindly (inverted and mixed meshes are common): a mesh counts as a solid only when
every edge, with coincident vertices welded (crease normals split them), is shared by exactly two faces that
run it in opposite directions, and every connected piece encloses a volume of the same sign."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from service.scene.normals import weld

# A piece whose signed volume is below this fraction of its bounding box's is flat or folded onto itself
# (a doubled sheet is closed by the edge test): no inside to trust.
MIN_VOLUME_FRACTION = 1e-9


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


NOT_SOLID = Solid()


def find(vertices: np.ndarray, faces: np.ndarray) -> Solid:
    """The mesh as solids: every edge, with coincident vertices welded (crease normals split them), shared
    by exactly two faces that run it in opposite directions, and every connected piece enclosing a volume of
    the same sign; otherwise NOT_SOLID (open, non-manifold, mixed winding, pieces wound both ways, no
    volume)."""
    if len(faces) < 4:
        return NOT_SOLID
    v = np.asarray(vertices, dtype=np.float64)
    fi = np.asarray(faces, dtype=np.int64)
    _, f = weld(v, fi)
    if np.any((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])):
        return NOT_SOLID
    n = int(f.max()) + 1
    a = f.reshape(-1)
    b = np.roll(f, -1, axis=1).reshape(-1)
    edges = a * n + b
    edges.sort()
    if np.any(edges[1:] == edges[:-1]):
        return NOT_SOLID  # a directed edge twice: non-manifold, or two faces wound against each other
    reverse = b * n + a
    reverse.sort()
    if not np.array_equal(edges, reverse):
        return NOT_SOLID  # an edge without its opposite: a hole or a flipped neighbour
    # Signed volume per connected piece (tetrahedra from the piece's own corner, for precision).
    graph = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(n, n))
    count, labels = connected_components(graph, directed=False)
    piece = labels[f[:, 0]]
    corners = v[fi]  # (F,3,3)
    p0, p1, p2 = corners[:, 0], corners[:, 1], corners[:, 2]
    origin = np.zeros((count, 3))
    origin[piece] = p0
    o = origin[piece]
    vol = np.einsum("ij,ij->i", p0 - o, np.cross(p1 - o, p2 - o))
    volumes = np.bincount(piece, weights=vol, minlength=count)
    extent = np.ptp(v, axis=0)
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
    vertex_piece[fi.reshape(-1)] = np.repeat(renumber[piece], 3)
    for arr in (bounds, vertex_piece):
        arr.setflags(write=False)
    return Solid(w, len(faces), bounds, vertex_piece)
