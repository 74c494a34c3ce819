"""The order a mesh's triangles are drawn in: nearby triangles together, so that the rasteriser shades each
vertex once per batch rather than once per triangle that uses it.

A rasteriser transforms the vertices of a batch of indices once each: llvmpipe splits an index list into
segments of ``SEGMENT`` indices and shades each distinct vertex of a segment once (Mesa's draw_pt_vsplit),
and a GPU's post-transform cache rewards the same locality at a smaller scale. A scanned mesh stored in
scan order scatters its neighbours across the list: the Stanford bunny's file order shades 1.9 vertices a
triangle by that count, sorted along a Morton curve through the face centroids 0.79 (a closed mesh has
about 0.5 vertices a triangle). Its G-buffer (back faces culled) went 29.9 -> 24.9 ms at 512² and 20.5 ->
16.3 ms at 256², the rocker arm's 0.92-0.96x, Spot's 0.98-1.04x (one llvmpipe thread, medians of 15-25
interleaved runs, loaded 2-core AMD EPYC). A mesher's strip order can beat the curve (fandisk:
0.72 against 0.78 by the count, and 11.9 against 13.3 ms), so the curve is taken only where the count says it
is clearly better (fandisk and the teapot keep their order).

The GPU copy's vertices are then renumbered in the order the drawn faces first use them (vertex_order): a
batch's vertices lie together in the vertex buffers, fetched in order. On the bunny's level 2 (17,364
triangles, 256² front view) that took the scissored draw (vertex work, setup and culling) from 1.36 to 1.04
ms and the G-buffer pass 0.88-0.92x (level / light mesh 2.9-3.3 -> 2.4-3.1 in the same runs; the light mesh,
in its own order, 1.00-1.05x; the rocker arm's level 1.00x); medians and minima of 40-60 interleaved runs, 2
llvmpipe threads, loaded 2-core AMD EPYC. The images are the same bit for bit: each vertex is shaded as
before and each triangle keeps its corners' order.

Only the draw order changes: the GPU copy's index buffer and the order of its vertex buffers; the ranges
the G-buffer draws apart (a solid part culled, the rest, occluder-only faces) keep their places. Chosen once, when a
worker uploads the mesh: 13 ms for the bunny (and 3 ms for its vertex order; 35 and 5 in whole-array NumPy,
the kernels' twins)."""

from __future__ import annotations

import numba
import numpy as np

SEGMENT = 1023  # indices per batch: llvmpipe's vsplit segment (1024) rounded down to whole triangles
# Take the curve only when it saves at least this fraction of the vertices shaded (the count is a model;
# near ties are not worth a different order).
MIN_SAVING = 0.1


def vertices_per_triangle(faces: np.ndarray, segment: int = SEGMENT) -> float:
    """Distinct vertices per triangle summed over consecutive batches of ``segment`` indices: what a
    rasteriser that shades each vertex of a batch once would shade, per triangle drawn."""
    idx = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1)
    if len(idx) == 0:
        return 0.0
    return float(_distinct_a_batch(idx, int(segment), int(idx.max()) + 1)) / (len(idx) // 3)


@numba.njit(nogil=True, cache=True)
def _distinct_a_batch(idx: np.ndarray, segment: int, n_vertices: int) -> int:  # pragma: no cover - compiled
    """Each vertex counted once a batch: the batch that last counted it, stamped by vertex (one pass; the
    twin's sort of 3.3M keys took 0.07-0.09 s of a 1.1M-triangle scan's upload)."""
    last = np.full(n_vertices, -1, np.int64)
    count = 0
    for i in range(idx.shape[0]):
        batch = i // segment
        if last[idx[i]] != batch:
            last[idx[i]] = batch
            count += 1
    return count


def vertices_per_triangle_numpy(faces: np.ndarray, segment: int = SEGMENT) -> float:
    """vertices_per_triangle by a sort of (batch, vertex) keys: its twin."""
    idx = np.asarray(faces, dtype=np.int64).reshape(-1)
    if len(idx) == 0:
        return 0.0
    keys = (np.arange(len(idx), dtype=np.int64) // segment) * (int(idx.max()) + 1) + idx
    keys.sort()
    return float(1 + np.count_nonzero(keys[1:] != keys[:-1])) / (len(idx) // 3)


def _spread10(x: np.ndarray) -> np.ndarray:
    """The bits of 10-bit integers spread to every third bit (a 3-D Morton code's interleave)."""
    x = x.astype(np.uint64)
    x = (x | (x << np.uint64(16))) & np.uint64(0x030000FF)
    x = (x | (x << np.uint64(8))) & np.uint64(0x0300F00F)
    x = (x | (x << np.uint64(4))) & np.uint64(0x030C30C3)
    return (x | (x << np.uint64(2))) & np.uint64(0x09249249)


def morton_order(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The faces sorted along a Morton curve through their centroids (1024 cells an axis of their box)."""
    v = np.ascontiguousarray(vertices, dtype=np.float32)
    return np.argsort(_morton_codes(v, np.ascontiguousarray(faces, dtype=np.int64)), kind="stable")


@numba.njit(nogil=True, cache=True)
def _morton_codes(v: np.ndarray, f: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """morton_codes_numpy's codes in two passes over the faces (the twin's dozen whole-array passes and
    gathers took 0.15-0.2 s of a 1.1M-triangle scan's upload), in the same float32 operations."""
    m = f.shape[0]
    c = np.empty((m, 3), np.float32)
    for t in range(m):
        for k in range(3):
            c[t, k] = v[f[t, 0], k] + v[f[t, 1], k] + v[f[t, 2], k]  # 3x the centroid: the box scales it away
    lo = np.empty(3, np.float32)
    span = np.empty(3, np.float32)
    for k in range(3):
        lo[k] = c[:, k].min()
        span[k] = max(c[:, k].max() - lo[k], np.float32(1e-30))
    code = np.zeros(m, np.uint64)
    for t in range(m):
        for k in range(3):
            q = min(max((c[t, k] - lo[k]) / span[k] * np.float32(1023), np.float32(0)), np.float32(1023))
            x = np.uint64(q)
            x = (x | (x << np.uint64(16))) & np.uint64(0x030000FF)
            x = (x | (x << np.uint64(8))) & np.uint64(0x0300F00F)
            x = (x | (x << np.uint64(4))) & np.uint64(0x030C30C3)
            x = (x | (x << np.uint64(2))) & np.uint64(0x09249249)
            code[t] |= x << np.uint64(k)
    return code


def morton_codes_numpy(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The faces' Morton codes (_morton_codes' twin)."""
    v, f = np.asarray(vertices, dtype=np.float32), np.asarray(faces)
    c = v[f[:, 0]] + v[f[:, 1]] + v[f[:, 2]]
    lo, hi = c.min(axis=0), c.max(axis=0)
    q = np.clip((c - lo) / np.maximum(hi - lo, 1e-30) * 1023, 0, 1023).astype(np.uint64)
    return _spread10(q[:, 0]) | (_spread10(q[:, 1]) << np.uint64(1)) | (_spread10(q[:, 2]) << np.uint64(2))


def draw_order(vertices: np.ndarray, faces: np.ndarray, ranges: list[tuple[int, int]]) -> np.ndarray | None:
    """The face order to draw in (new position -> face number), each of ``ranges`` (start, end) sorted
    along the curve where that shades clearly fewer vertices than the file's order, and kept in place;
    None when the file's order stays everywhere."""
    f = np.asarray(faces)
    order = np.arange(len(f), dtype=np.int64)
    changed = False
    for start, end in ranges:
        if end - start < 2 * SEGMENT // 3:
            continue  # one batch: nothing to gain
        part = f[start:end]
        curve = morton_order(vertices, part)
        if vertices_per_triangle(part[curve]) <= (1 - MIN_SAVING) * vertices_per_triangle(part):
            order[start:end] = start + curve
            changed = True
    return order if changed else None


def vertex_order(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """The vertices in the order the (drawn) faces first use them, unused ones last (new position -> vertex
    number): the GPU copy's vertex buffers in this order, the vertices a batch fetches lie together and in
    the order it fetches them."""
    return _first_use(np.ascontiguousarray(faces, dtype=np.int64).reshape(-1), int(n_vertices))


@numba.njit(nogil=True, cache=True)
def _first_use(idx: np.ndarray, n_vertices: int) -> np.ndarray:  # pragma: no cover - compiled
    """vertex_order in one pass over the indices and one over the vertices (the twin's minimum.at and
    argsort took 0.07-0.1 s of a 1.1M-triangle scan's upload)."""
    order = np.empty(n_vertices, np.int64)
    seen = np.zeros(n_vertices, np.bool_)
    k = 0
    for i in range(idx.shape[0]):
        if not seen[idx[i]]:
            seen[idx[i]] = True
            order[k] = idx[i]
            k += 1
    for vertex in range(n_vertices):
        if not seen[vertex]:
            order[k] = vertex
            k += 1
    return order


def vertex_order_numpy(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """vertex_order by each vertex's first index and a stable argsort: its twin."""
    idx = np.asarray(faces, dtype=np.int64).reshape(-1)
    first = np.full(int(n_vertices), len(idx), dtype=np.int64)
    np.minimum.at(first, idx, np.arange(len(idx), dtype=np.int64))
    return np.argsort(first, kind="stable")


def warm_up() -> None:
    """Compile (or load from Numba's cache) the kernels, so that a worker's first upload does not."""
    v, f = np.eye(3, dtype=np.float32), np.array([[0, 1, 2]])
    vertices_per_triangle(f)
    morton_order(v, f)
    vertex_order(f, 3)
