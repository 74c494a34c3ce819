"""Embree called directly (service/render/embree_native.py) against embreex, which it replaces for occlusion
queries: the same answer ray for ray and the same AO bit for bit, the fallback when it is switched off."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import trimesh
from embreex import mesh_construction, rtcore_scene

import service.render.raytrace as rt
from service.render import cpu_methods, embree_hits, embree_native
from service.render.embree_hits import PixelRays
from service.settings import get_settings


def _scene() -> tuple[np.ndarray, np.ndarray]:
    """Spheres, boxes and a floor whose triangles meet edge to edge and in T-junctions."""
    parts = [
        trimesh.creation.icosphere(subdivisions=3),
        trimesh.creation.box((0.6, 1.4, 0.6)).apply_translation((1.1, 0.2, 0.0)),
        trimesh.creation.box((4.0, 0.1, 4.0)).apply_translation((0.0, -1.05, 0.0)),
        trimesh.creation.icosphere(subdivisions=1, radius=0.3).apply_translation((-1.0, -0.7, 0.6)),
    ]
    m = trimesh.util.concatenate(parts)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _embreex(v: np.ndarray, f: np.ndarray) -> rtcore_scene.EmbreeScene:
    scene = rtcore_scene.EmbreeScene()
    mesh_construction.TriangleMesh(scene, v.astype(np.float32), f.astype(np.int32))
    return scene


def _rays(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    o = rng.uniform(-2, 2, (n, 3)).astype(np.float32)
    o[: n // 4] = 0.0  # from inside a sphere: every ray occluded
    o[n // 4 : n // 4 + 64] = [1.1, 0.2, 0.3]  # on a box face
    d = rng.normal(size=(n, 3))
    d[:8] = [[1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0], [0, -1, 0], [0, 0, -1], [1, 1, 0], [0, 1e-30, 1]]
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    t = rng.uniform(0.0, 3.0, n).astype(np.float32)
    t[-5:] = [0.0, 1e-30, 1e37, np.inf, 0.5]
    return o, d, t


def test_the_library_is_found_and_is_embree_4() -> None:
    assert embree_native.available(), embree_native.unavailable_reason()
    v, f = _scene()
    assert isinstance(rt.Tracer(v, f)._scene, embree_native.NativeScene)


@pytest.mark.parametrize("n", [1, 7, 8, 9, 5003])  # packets of eight, the last one partly masked off
def test_occlusion_answers_as_embreex_does_ray_for_ray(n: int) -> None:
    v, f = _scene()
    rng = np.random.default_rng(n)
    o, d, t = _rays(rng, max(n, 80))
    o, d, t = o[-n:], d[-n:], t[-n:]
    native = embree_native.NativeScene(v.astype(np.float32), f.astype(np.int32))
    got = native.run(o, d, dists=t, query="OCCLUDED")
    want = _embreex(v, f).run(o, d, dists=t, query="OCCLUDED")
    assert got.dtype == np.int32 and np.array_equal(got, want)
    if n > 1000:
        assert 0.2 < (got == 0).mean() < 0.9  # both answers occur
    # no dists: unbounded, as embreex's default
    assert np.array_equal(native.run(o, d, query="OCCLUDED"), _embreex(v, f).run(o, d, query="OCCLUDED"))


def test_closest_hits_go_to_embreex() -> None:
    v, f = _scene()
    rng = np.random.default_rng(1)
    o, d, _ = _rays(rng, 500)
    got = embree_native.NativeScene(v.astype(np.float32), f.astype(np.int32)).run(o, d, output=True)
    want = _embreex(v, f).run(o, d, output=True)
    for k in ("primID", "geomID", "tfar", "u", "v", "Ng"):
        assert np.array_equal(got[k], want[k]), k


@pytest.mark.parametrize("n", [1, 9, 3000])
def test_native_closest_hits_are_embreex_s(n: int) -> None:
    """rtcIntersect1 from the compiled loop (embree_hits.closest): the primID, tfar and barycentrics embreex
    gives, bit for bit, and misses as -1 and inf (what the tracer's primary rays read)."""
    v, f = _scene()
    o, d, _ = _rays(np.random.default_rng(n), max(n, 80))
    o, d = o[-n:], d[-n:]
    tfar, prim, u, w = embree_hits.closest(embree_native.NativeScene(v.astype(np.float32), f.astype(np.int32)), o, d)
    want = _embreex(v, f).run(o, d, output=True)
    hit = want["primID"] >= 0
    assert np.array_equal(prim, np.where(hit, want["primID"], -1))
    assert np.array_equal(tfar[hit], want["tfar"][hit]) and np.isinf(tfar[~hit]).all()
    assert np.array_equal(u[hit], want["u"][hit]) and np.array_equal(w[hit], want["v"][hit])
    if n > 1000:
        assert 0.2 < hit.mean() < 0.9


@pytest.mark.parametrize("orthographic", [False, True])
def test_camera_points_are_their_numpy_twin(monkeypatch: pytest.MonkeyPatch, orthographic: bool) -> None:
    """cpu_methods.camera_points (one compiled loop: the pixel's ray, rtcIntersect1, the hit rebuilt, stepped
    back and lifted, the vertex normals interpolated) against camera_points_numpy on embreex: the same
    hits, points, normals and smooth normals, misses included."""
    from service.scene.camera import look_at

    v, f = _scene()
    mesh = trimesh.Trimesh(v, f, process=False)
    vn = mesh.vertex_normals.astype(np.float32)
    w, h = 48, 40
    c2w = look_at(np.array([2.5, 1.5, 3.0]), np.array([0.0, -0.3, 0.0]), np.array([0.0, 1.0, 0.0]))
    rng = np.random.default_rng(3)
    col_ray = np.linspace(-1.6, 1.6, w) if orthographic else np.linspace(-0.5, 0.5, w)
    row_ray = np.linspace(1.3, -1.3, h) if orthographic else np.linspace(0.4, -0.4, h)
    pixels = np.sort(rng.choice(w * h, 1200, replace=False))
    rays = PixelRays(w, col_ray, row_ray, orthographic, c2w[:3, :3], c2w[:3, 3])
    args = (pixels, rays, 1e-5, 2e-3, vn)
    native = rt.Tracer(v, f)
    p, n, hit, smooth = cpu_methods.camera_points(native, *args)
    p2, n2, hit2, smooth2 = cpu_methods.camera_points_numpy(_tracer_without_native(monkeypatch, v, f), *args)
    assert np.array_equal(hit, hit2) and 0.3 < hit.mean() < 0.95, hit.mean()
    assert np.allclose(p[hit], p2[hit], rtol=0, atol=1e-9)
    assert np.allclose(n[hit], n2[hit], rtol=0, atol=1e-9) and np.allclose(smooth[hit], smooth2[hit], atol=1e-6)
    assert np.allclose(np.linalg.norm(smooth[hit], axis=1), 1.0, atol=1e-6)
    # both normals face the camera (the ray runs against them)
    ray = -c2w[:3, 2] if orthographic else p[hit] - c2w[:3, 3]
    assert (np.einsum("ij,ij->i", np.broadcast_to(ray, n[hit].shape), n[hit]) < 0).all()
    assert (np.einsum("ij,ij->i", np.broadcast_to(ray, n[hit].shape), smooth[hit]) <= 0).all()
    without = cpu_methods.camera_points(native, *args[:-1])
    assert without[3] is None and np.array_equal(without[0][hit], p[hit])


def _tracer_without_native(monkeypatch: pytest.MonkeyPatch, v: np.ndarray, f: np.ndarray) -> rt.Tracer:
    with monkeypatch.context() as m:
        m.setattr(embree_native, "available", lambda: False)
        tracer = rt.Tracer(v, f)
    assert isinstance(tracer._scene, rtcore_scene.EmbreeScene)
    return tracer


@pytest.mark.parametrize("rays", [1, 5, 8, 64, 300])
def test_ambient_occlusion_is_embreex_s_bit_for_bit(monkeypatch: pytest.MonkeyPatch, rays: int) -> None:
    """The fused loop (rays made, traced and counted a batch at a time) against rays made into buffers and
    traced by embreex: the same AO, and the same bent normals (those still go through buffers)."""
    v, f = _scene()
    mesh = trimesh.Trimesh(v, f, process=False)
    p, fi = trimesh.sample.sample_surface(mesh, 2000, seed=rays)
    n = mesh.face_normals[fi]
    native, plain = rt.Tracer(v, f), _tracer_without_native(monkeypatch, v, f)
    p = p + native.epsilon * n
    ids = np.random.default_rng(rays).permutation(4000)[:2000]
    a = native.ambient_occlusion(p, n, 0.7, rays, seed=4, point_ids=ids)
    b = plain.ambient_occlusion(p, n, 0.7, rays, seed=4, point_ids=ids)
    assert a.tobytes() == b.tobytes() and 0.3 < a.mean() < 0.99
    a2, bent_a = native.ambient_occlusion(p, n, 0.7, rays, seed=4, point_ids=ids, bent=True)
    b2, bent_b = plain.ambient_occlusion(p, n, 0.7, rays, seed=4, point_ids=ids, bent=True)
    assert a2.tobytes() == a.tobytes() == b2.tobytes() and bent_a.tobytes() == bent_b.tobytes()
    # A part of the pattern for the points an index picks (the phased trace's second part), in place: what
    # the picked points alone get, on either path.
    pick = np.random.default_rng(rays + 1).permutation(2000)[:700]
    part = (rays // 2, rays) if rays > 1 else (0, 1)
    alone = native.ambient_occlusion(p[pick], n[pick], 0.7, rays, seed=4, point_ids=ids[pick], part=part)
    for tracer in (native, plain):
        prepared = tracer.prepare(p, n, 4, point_ids=ids)
        assert tracer.occlusion(prepared, 0.7, rays, part=part, index=pick).tobytes() == alone.tobytes()


def test_the_fast_mode_answers_otherwise_only_from_a_surface() -> None:
    """Without robust mode (rtao's scenes in the render worker) an occlusion ray answers as the robust scene's, but
    for rays that start on a surface (robust mode sees it at t = 0) or have no length; AO from lifted points
    as the service traces them: the same but for a rare ray slipping through an edge, towards open."""
    v, f = _scene()
    v32, f32 = v.astype(np.float32), f.astype(np.int32)
    fast, robust = embree_native.NativeScene(v32, f32, robust=False), embree_native.NativeScene(v32, f32)
    assert not fast.robust and robust.robust
    n = 20000
    o, d, t = _rays(np.random.default_rng(11), n)
    differ = np.flatnonzero(fast.run(o, d, dists=t, query="OCCLUDED") != robust.run(o, d, dists=t, query="OCCLUDED"))
    on_face = (differ >= n // 4) & (differ < n // 4 + 64)
    assert len(differ) and (on_face | (t[differ] <= 1e-30)).all(), differ[~on_face]
    mesh = trimesh.Trimesh(v, f, process=False)
    p, fi = trimesh.sample.sample_surface(mesh, 4000, seed=5)
    nrm = mesh.face_normals[fi]
    a_fast, a_robust = (
        rt.Tracer(v, f, robust=r).ambient_occlusion(p + 1e-4 * nrm, nrm, 0.7, 64, seed=2) for r in (False, True)
    )
    assert 0.3 < a_robust.mean() < 0.99
    assert (a_fast >= a_robust).all() and np.count_nonzero(a_fast != a_robust) <= 2


def test_the_render_worker_traces_in_the_fast_mode() -> None:
    from service.render.job import MeshData

    v, f = _scene()
    mesh = MeshData("fast", v.astype(np.float32), np.zeros_like(v, dtype=np.float32), f.astype(np.uint32))
    scene = cpu_methods.TracerCache(2).get(mesh).native
    assert scene is not None and not scene.robust
    assert cpu_methods.TracerCache(2, robust=True).get(mesh).native.robust  # the reference method's
    assert rt.Tracer(v, f).native.robust  # the benchmarks' references (bench/reference_cache.py), the bakes'


@pytest.fixture
def fresh_settings() -> Iterator[None]:
    get_settings.cache_clear()
    yield
    get_settings.cache_clear()


def test_switched_off_by_the_environment(monkeypatch: pytest.MonkeyPatch, fresh_settings: None) -> None:
    monkeypatch.setattr(embree_native, "_LOADED", False)
    monkeypatch.setattr(embree_native, "_LIB", None)
    monkeypatch.setattr(embree_native, "_WHY", None)
    monkeypatch.setenv("SSAO_EMBREE_NATIVE", "false")
    assert not embree_native.available()
    assert embree_native.unavailable_reason() == "SSAO_EMBREE_NATIVE is off"
    v, f = _scene()
    assert isinstance(rt.Tracer(v, f)._scene, rtcore_scene.EmbreeScene)
    with pytest.raises(RuntimeError, match="unavailable"):
        embree_native.NativeScene(v.astype(np.float32), f.astype(np.int32))


def test_a_library_that_is_not_embree_4_is_refused(monkeypatch: pytest.MonkeyPatch, fresh_settings: None) -> None:
    import ctypes.util

    monkeypatch.setattr(embree_native, "_LOADED", False)
    monkeypatch.setattr(embree_native, "_LIB", None)
    monkeypatch.setattr(embree_native, "_WHY", None)
    monkeypatch.delenv("SSAO_EMBREE_NATIVE", raising=False)
    libc = ctypes.util.find_library("c")
    assert libc
    monkeypatch.setattr(embree_native, "_candidates", lambda: [libc])
    assert not embree_native.available()
    assert "rtcNewDevice" in (embree_native.unavailable_reason() or "")
