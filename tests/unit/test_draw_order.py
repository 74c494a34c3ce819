"""The draw order of a mesh's triangles (service/render/draw_order.py): a permutation that keeps the ranges
the G-buffer draws apart, taken only where it shades clearly fewer vertices a batch."""

from __future__ import annotations

import numpy as np
import trimesh

from service.render import draw_order


def _grid_sphere() -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.icosphere(subdivisions=4)  # 5,120 faces, already in a local (subdivision) order
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_vertices_per_triangle_counts_distinct_vertices_a_batch() -> None:
    faces = np.array([[0, 1, 2], [2, 1, 3], [4, 5, 6]])
    assert draw_order.vertices_per_triangle(faces, segment=9) == 7 / 3  # one batch, 7 distinct
    assert draw_order.vertices_per_triangle(faces, segment=3) == 9 / 3  # a triangle a batch: 3 each


def test_a_scattered_order_is_sorted_and_a_local_one_kept() -> None:
    v, f = _grid_sphere()
    rng = np.random.default_rng(1)
    shuffled = f[rng.permutation(len(f))]
    order = draw_order.draw_order(v, shuffled, [(0, len(f))])
    assert order is not None
    assert np.array_equal(np.sort(order), np.arange(len(f)))  # a permutation of the faces
    before, after = (draw_order.vertices_per_triangle(x) for x in (shuffled, shuffled[order]))
    assert after < 0.5 * before  # random order shades ~3 vertices a triangle; the curve well under half
    # The sorted order is as good as the curve makes it: sorting it again changes nothing worth taking.
    assert draw_order.draw_order(v, shuffled[order], [(0, len(f))]) is None


def test_ranges_keep_their_places() -> None:
    v, f = _grid_sphere()
    rng = np.random.default_rng(2)
    shuffled = f[rng.permutation(len(f))]
    cuts = [(0, 3000), (3000, 5000), (5000, len(f))]  # solid part, the rest, occluder-only faces
    order = draw_order.draw_order(v, shuffled, cuts)
    assert order is not None
    for start, end in cuts:
        assert np.array_equal(np.sort(order[start:end]), np.arange(start, end))
    # A range of fewer than one batch of triangles stays as it is.
    assert np.array_equal(order[5000:], np.arange(5000, len(f)))


def test_vertex_order_is_first_use_with_unused_vertices_last() -> None:
    faces = np.array([[5, 2, 7], [2, 0, 5], [7, 3, 0]])
    order = draw_order.vertex_order(faces, 9)
    assert order.tolist() == [5, 2, 7, 0, 3, 1, 4, 6, 8]  # as the faces first name them, then 1, 4, 6, 8
    renumber = np.empty(9, dtype=np.int64)
    renumber[order] = np.arange(9)
    assert renumber[faces].tolist() == [[0, 1, 2], [1, 3, 0], [2, 4, 3]]  # each new vertex the next number


def _meshes() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(3)
    v, f = _grid_sphere()
    flat = np.c_[rng.random((50, 2)), np.zeros(50)]  # a zero extent on one axis: the 1e-30 floor
    return {
        "sphere": (v, f),
        "sphere-shuffled": (v, f[rng.permutation(len(f))]),
        "far-offset": (v * 1e-3 + 1e4, f),  # float32 rounding of a box far from the origin
        "flat": (flat, rng.integers(0, 50, (300, 3))),
        "unused-vertices": (rng.normal(size=(400, 3)), rng.integers(100, 300, (500, 3))),
    }


def test_compiled_kernels_are_their_twins() -> None:
    for name, (v, f) in _meshes().items():
        assert np.array_equal(draw_order._morton_codes(np.float32(v), f), draw_order.morton_codes_numpy(v, f)), name
        for seg in (3, 9, draw_order.SEGMENT):
            assert draw_order.vertices_per_triangle(f, seg) == draw_order.vertices_per_triangle_numpy(f, seg), name
        n = len(v) + 5  # and vertices no face uses past the last index
        assert np.array_equal(draw_order.vertex_order(f, n), draw_order.vertex_order_numpy(f, n)), name
