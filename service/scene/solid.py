"""Which meshes bound solids: a closed surface, wound consistently, is seen only from outside when the camera
is outside it, so its back faces are always hidden behind its front faces and the G-buffer may cull them
(service/render/pipeline.py). On llvmpipe that halves the triangles a dense mesh sends down the rasteriser:
the 69k-triangle bunny's G-buffer at 512² took 78 ms with every face drawn and 30 ms with back faces culled
(AMD EPYC, one llvmpipe thread, best of 7).

Winding is not trusted blindly (inverted and mixed meshes are common): a mesh counts as a solid only when
every edge, with coincident vertices welded (crease normals split them), is shared by exactly two faces that
run it in opposite directions, and every connected piece encloses a volume of the same sign."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

# A piece whose signed volume is below this fraction of its bounding box's is flat or folded onto itself
# (a doubled sheet is closed by the edge test): no inside to trust.
MIN_VOLUME_FRACTION = 1e-9


def winding(vertices: np.ndarray, faces: np.ndarray) -> int:
    """+1: the faces close solids, counter-clockwise seen from outside (back faces are the far side); -1: the
    same, clockwise (inverted: front faces are the far side); 0: not a solid (open, non-manifold, mixed
    winding, pieces wound both ways, or no volume)."""
    if len(faces) < 4:
        return 0
    v = np.asarray(vertices, dtype=np.float64)
    _, weld = np.unique(v, axis=0, return_inverse=True)
    f = weld.reshape(-1)[np.asarray(faces, dtype=np.int64)]
    if np.any((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])):
        return 0
    n = int(weld.max()) + 1
    a = f.reshape(-1)
    b = np.roll(f, -1, axis=1).reshape(-1)
    edges = a * n + b
    edges.sort()
    if np.any(edges[1:] == edges[:-1]):
        return 0  # a directed edge twice: non-manifold, or two faces wound against each other
    reverse = b * n + a
    reverse.sort()
    if not np.array_equal(edges, reverse):
        return 0  # an edge without its opposite: a hole or a flipped neighbour
    # Signed volume per connected piece (tetrahedra from the piece's own corner, for precision).
    graph = coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    piece = labels[f[:, 0]]
    p0, p1, p2 = (v[np.asarray(faces, dtype=np.int64)[:, k]] for k in range(3))
    origin = np.zeros((labels.max() + 1, 3))
    origin[piece] = p0
    o = origin[piece]
    vol = np.einsum("ij,ij->i", p0 - o, np.cross(p1 - o, p2 - o))
    volumes = np.bincount(piece, weights=vol)
    extent = np.ptp(v, axis=0)
    least = MIN_VOLUME_FRACTION * 6.0 * float(np.prod(np.maximum(extent, 1e-30)))
    if np.all(volumes > least):
        return 1
    if np.all(volumes < -least):
        return -1
    return 0
