"""The per-vertex bake's compiled preparation (service/render/bake_kernels.py) against its NumPy twins, bit
for bit, and what bake.py builds from it: the welding load_mesh does, a tracing order that changes nothing,
scenes and AO points kept between bakes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from service.render import bake as bk
from service.render import bake_kernels as kernels
from service.scene import normals as normals_module
from service.scene.bake_source import source_from_arrays


@pytest.mark.parametrize("n", [0, 1, 2, 1000, 50000])
def test_unique_first_is_np_unique(n: int) -> None:
    rng = np.random.default_rng(n)
    keys = rng.integers(0, max(n // 3, 1), n).astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
    keys[: n // 10] = np.uint64(2**64 - 1)  # the largest key, repeated
    first, inverse = kernels.unique_first(keys)
    want_first, want_inverse = kernels.unique_first_numpy(keys)
    assert np.array_equal(first, want_first) and np.array_equal(inverse, want_inverse)


def test_rows_agree_finds_a_collision() -> None:
    rows = np.array([[1, 2], [3, 4], [1, 2], [3, 5]], dtype=np.uint32)
    keys = np.uint64([7, 9, 7, 9])  # rows 1 and 3 differ but share a key
    first, inverse = kernels.unique_first(keys)
    assert not kernels.rows_agree(first, inverse, rows) and not kernels.rows_agree_numpy(first, inverse, rows)
    keys[3] = 11
    first, inverse = kernels.unique_first(keys)
    assert kernels.rows_agree(first, inverse, rows) and kernels.rows_agree_numpy(first, inverse, rows)


def _meshes() -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(4)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    box = trimesh.creation.box((1.0, 2.0, 0.5))
    soup_v = rng.normal(size=(300, 3)) * 1e3
    soup_f = rng.integers(0, 300, (400, 3))
    sliver = np.array([[0, 0, 0], [1, 0, 0], [2, 1e-9, 0], [0, 1, 0]], dtype=np.float64)
    return [
        (np.asarray(sphere.vertices), np.asarray(sphere.faces)),
        (np.asarray(box.vertices), np.asarray(box.faces)),
        (soup_v, soup_f),
        (sliver, np.array([[0, 1, 2], [0, 2, 3]])),
    ]


@pytest.mark.parametrize("case", range(4))
def test_corner_angles_and_mean_normals_are_their_twins(case: int) -> None:
    v, f = _meshes()[case]
    angles = kernels.corner_angles(v, f)
    # Within an ulp, not bit for bit: the kernel's atan2 is libm's, NumPy's (2.4: vectorised) may round the
    # other way (116 of 3840 corners, 2.2e-16 at most).
    np.testing.assert_array_max_ulp(angles, kernels.corner_angles_numpy(v, f), maxulp=1)
    src = source_from_arrays(v, f, normals="smooth")
    welded, count = bk.weld_ids(src.vertices)
    corner = welded[src.faces.reshape(-1)]
    a = kernels.corner_angles(src.vertices, src.faces).reshape(-1)
    own = src.corner_normals.reshape(-1, 3)
    got = kernels.mean_normals(corner, count, a, own)
    assert got.tobytes() == kernels.mean_normals_numpy(corner, count, a, own).tobytes()
    assert np.allclose(np.linalg.norm(got, axis=1), 1.0)


def test_weld_ids_are_load_mesh_s_welding() -> None:
    m = trimesh.creation.icosphere(subdivisions=2)
    v = np.concatenate([m.vertices, m.vertices[::3], [[0.0, -0.0, 0.0], [-0.0, 0.0, -0.0]]])
    ids, count = bk.weld_ids(v)
    _, want = normals_module.weld(v, np.arange(len(v))[:, None])
    assert np.array_equal(ids, want.reshape(-1)) and count == len(m.vertices) + 1
    # ids follow positions, not the file's order
    perm = np.random.default_rng(0).permutation(len(v))
    ids2, _ = bk.weld_ids(v[perm])
    assert np.array_equal(ids2, ids[perm])


def test_morton_codes_are_their_twin_and_order_neighbours() -> None:
    rng = np.random.default_rng(2)
    p = rng.uniform(-5, 5, (4000, 3))
    p[:3] = p[0]  # ties
    codes = kernels.morton_codes(p)
    assert np.array_equal(codes, kernels.morton_codes_numpy(p))
    assert codes.max() < 2**30 and codes[0] == codes[1]
    order = kernels.morton_order(p)
    assert np.array_equal(np.sort(order), np.arange(len(p)))
    # consecutive points along the curve are much closer than random pairs
    step = np.linalg.norm(np.diff(p[order], axis=0), axis=1).mean()
    assert step < 0.2 * np.linalg.norm(np.diff(p, axis=0), axis=1).mean()
    assert len(kernels.morton_order(np.zeros((0, 3)))) == 0
    assert np.array_equal(kernels.morton_codes(np.ones((3, 3))), np.zeros(3, np.uint64))  # a single point


def _bumpy() -> bk.BakeSource:
    m = trimesh.creation.icosphere(subdivisions=3)
    v = np.asarray(m.vertices)
    r = 1.0 + 0.3 * np.sin(6 * v[:, 0]) * np.sin(6 * v[:, 1]) * np.sin(6 * v[:, 2])
    return source_from_arrays(v * r[:, None], m.faces, normals="smooth")


def test_tracing_order_changes_no_value(monkeypatch: pytest.MonkeyPatch) -> None:
    src = _bumpy()
    opts = bk.BakeOptions(outputs=("vertex",), samples=16, radius=0.4)
    a = bk.bake_arrays(src, opts, None, None).vertex_ao
    monkeypatch.setattr(kernels, "morton_order", lambda p: np.arange(len(p))[::-1])
    monkeypatch.setattr(bk, "CHUNK_POINTS", 100)
    b = bk.bake_arrays(src, opts, None, None).vertex_ao
    assert a is not None and b is not None and a.tobytes() == b.tobytes()


def test_prepared_scenes_are_reused_and_bounded() -> None:
    src, other = _bumpy(), source_from_arrays(*_meshes()[1], normals="flat")
    opts = bk.BakeOptions(outputs=("vertex",), samples=16, radius=0.4)
    cold = bk.bake_arrays(src, opts, None, None)
    prepared = bk.PreparedScenes(size=2)
    first = bk.bake_arrays(src, opts, None, None, prepared=prepared)
    again = bk.bake_arrays(src, opts, None, None, prepared=prepared)
    assert not cold.info["scene_cached"] and not first.info["scene_cached"] and again.info["scene_cached"]
    assert cold.vertex_ao.tobytes() == first.vertex_ao.tobytes() == again.vertex_ao.tobytes()
    assert prepared.tracer(src, 0.4, False)[1] and prepared.vertex_points(src)[1]
    # the ground's size follows R: another radius is another scene; without the ground R does not matter
    assert not prepared.tracer(src, 0.5, True)[1] and prepared.tracer(src, 0.5, True)[1]
    assert prepared.tracer(src, 0.9, False)[1]
    prepared.tracer(other, 0.4, False)  # a third scene: the least recently used one (the ground's) goes
    assert [k[:2] for k in prepared._tracers] == [(src.key, False), (other.key, False)]
    tiny = bk.PreparedScenes(size=4, max_triangles=len(src.faces) + 1)
    tiny.tracer(src, 0.4, False)
    tiny.tracer(other, 0.4, False)
    assert list(k[0] for k in tiny._tracers) == [other.key]  # over the budget: only the newest stays
    big = bk.PreparedScenes(size=4, max_triangles=1)
    assert not big.tracer(src, 0.4, False)[1] and big.tracer(src, 0.4, False)[1]  # the newest always stays


def test_the_bake_worker_keeps_the_scene_between_bakes_of_a_mesh() -> None:
    from service.render.bake_worker import BakeContext, BakeJob, run_bake

    state = BakeContext()
    src = _bumpy()
    job = BakeJob("a", src, bk.BakeOptions(outputs=("vertex",), samples=8, radius=0.4))
    first, second = run_bake(job, state), run_bake(job, state)
    assert not first["info"]["scene_cached"] and second["info"]["scene_cached"]
    assert first["files"]["vertex_ao.npy"] == second["files"]["vertex_ao.npy"]
