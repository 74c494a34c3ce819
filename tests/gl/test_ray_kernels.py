"""The compiled loops of the CPU ray tracer against their NumPy twins, bit for bit, and the tracer's threading:
the thread count it is given, results independent of it."""

from __future__ import annotations

import numpy as np
import pytest

import service.render.raytrace as rt
from service.render import packing, ray_kernels, ray_pattern
from service.render.cpu_methods import TracerCache, gbuffer_surface, phase_plan, phased_ao, rtao
from service.render.job import MeshData, RenderJob
from service.render.methods import METHODS
from service.scene.samples import box, combine
from tests.conftest import make_camera, render


def _normals(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    # the frame's special cases: the poles, -0.0 (sign +1, like the twin's nz >= 0), axis-aligned normals
    v[:6] = [[0, 0, 1], [0, 0, -1], [0.6, 0.8, -0.0], [1, 0, 0], [0, -1, 0], [1e-30, 0, -1]]
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("rays", [1, 3, 8, 64])
def test_occlusion_rays_match_the_numpy_twin(rays: int) -> None:
    rng = np.random.default_rng(rays)
    n = 501
    points = rng.uniform(-50, 50, (n, 3))
    normals = np.ascontiguousarray(_normals(rng, n).T)
    shift, angle = ray_pattern.point_randoms(7, np.arange(n))
    shift[:3] = [0.0, np.nextafter(np.float32(1), np.float32(0)), 0.5]  # the wrap at u = 1 and its edges
    cos_a, sin_a = np.cos(angle), np.sin(angle)
    base_u, cos_phi, sin_phi = ray_pattern.hammersley_disk(rays)
    out = [np.full((n * rays, 3), np.nan, np.float32) for _ in range(4)]
    no_index, index = np.zeros(0, np.int64), rng.permutation(n)[:300].astype(np.int64)
    # a chunk that does not start at 0 writes from row 0; an index picks points in its own order
    for start, stop, sel in ((0, n, no_index), (17, 230, no_index), (0, 300, index), (40, 120, index)):
        args = (points, normals, 1e-4, shift, cos_a, sin_a, base_u, cos_phi, sin_phi, start, stop, sel)
        ray_kernels.occlusion_rays(*args, out[0], out[1])
        ray_kernels.occlusion_rays_numpy(*args, out[2], out[3])
        m = (stop - start) * rays
        assert out[0][:m].tobytes() == out[2][:m].tobytes()  # origins
        assert out[1][:m].tobytes() == out[3][:m].tobytes()  # directions
        d = out[1][:m].astype(np.float64)
        assert np.allclose(np.linalg.norm(d, axis=1), 1, atol=1e-6)
        # every ray leaves into its point's hemisphere
        picked = sel[start:stop] if len(sel) else np.arange(start, stop)
        nrm = np.repeat(normals[:, picked].T, rays, axis=0)
        assert np.all(np.einsum("ij,ij->i", d, nrm) > 0)
        if len(sel):  # the same rays as the picked points' own, unindexed
            alone = [np.empty((m, 3), np.float32) for _ in range(2)]
            pick = (points[picked], np.ascontiguousarray(normals[:, picked]), 1e-4, shift[picked])
            ray_kernels.occlusion_rays_numpy(
                *pick, cos_a[picked], sin_a[picked], base_u, cos_phi, sin_phi, 0, stop - start, no_index, *alone
            )
            assert out[0][:m].tobytes() == alone[0].tobytes() and out[1][:m].tobytes() == alone[1].tobytes()


def test_point_randoms_match_the_numpy_twin() -> None:
    ids = np.concatenate([np.arange(1000), [2**31, 2**40 + 3, 2**62]]).astype(np.int64)
    for seed in (0, 1, 2**63 + 5):
        shift, angle = np.zeros(len(ids), np.float32), np.zeros(len(ids), np.float32)
        ray_kernels.point_randoms(ids, ray_pattern.seed_key(seed), 0, len(ids), shift, angle)
        s2, a2 = ray_pattern.point_randoms(seed, ids)
        assert shift.tobytes() == s2.tobytes() and angle.tobytes() == a2.tobytes()
        assert shift.min() >= 0 and shift.max() < 1 and angle.min() >= 0 and angle.max() < 2 * np.pi


def test_screen_randoms_match_the_numpy_twin() -> None:
    for width in (1, 7, 640, 8192):
        ids = np.concatenate([np.arange(3000), [width * 8191 + width - 1, 2**31]]).astype(np.int64)
        for seed in (0, 3, 2**63 + 5):
            shift, angle = np.zeros(len(ids), np.float32), np.zeros(len(ids), np.float32)
            c, s, offsets = ray_pattern.screen_terms(seed)
            ray_kernels.screen_randoms(ids, width, c, s, offsets, 0, len(ids), shift, angle)
            s2, a2 = ray_pattern.screen_randoms(seed, ids, width)
            assert shift.tobytes() == s2.tobytes() and angle.tobytes() == a2.tobytes()
            assert shift.min() >= 0 and shift.max() < 1 and angle.min() >= 0 and angle.max() < 2 * np.pi


def test_rtaos_pixels_take_the_screen_pattern_and_the_reference_the_hash(pipeline, monkeypatch) -> None:
    """rtao prepares its pixels with their grid's width (ray_pattern.screen_randoms), the reference without."""
    seen: list[int | None] = []
    prepare = rt.Tracer.prepare

    def spy(self, *args, grid_width=None, **kwargs):
        seen.append(grid_width)
        return prepare(self, *args, grid_width=grid_width, **kwargs)

    monkeypatch.setattr(rt.Tracer, "prepare", spy)
    g, camera, _ = _floor_and_box("kernels-pattern", width=40, height=30)
    for method in ("rtao", "reference"):
        seen.clear()
        res = render(pipeline, g, camera, method=method, samples=8, outputs=("ao",))
        assert res.ao.shape == (30, 40) and seen == ([40] if method == "rtao" else [None]), (method, seen)


def test_open_fraction_matches_the_numpy_twin() -> None:
    rng = np.random.default_rng(3)
    for rays in (1, 5, 32):
        hits = -rng.integers(0, 2, 40 * rays).astype(np.int32)  # 0 = hit, -1 = miss
        a, b = np.full(50, 9, np.float32), np.full(50, 9, np.float32)
        ray_kernels.open_fraction(hits, rays, a, 10)
        ray_kernels.open_fraction_numpy(hits, rays, b, 10)
        assert a.tobytes() == b.tobytes() and np.all(a[:10] == 9)


def _whole_image_surface(job: RenderJob, gbuffer: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What gbuffer_surface computes, the plain way: decode every texel with packing's twin, then mask."""
    cam = job.camera
    mask = packing.unpack_mask(gbuffer)
    pos = packing.reconstruct_positions(gbuffer, cam.far, cam.scale, cam.offset)[mask]
    to_eye = packing.pixel_to_eye(cam.width, cam.height, cam.scale, cam.offset)
    nrm = packing.unpack_normal_encoded(gbuffer, job.normal_encoding, to_eye)[mask]
    c2w = cam.camera_to_world
    return mask, pos @ c2w[:3, :3].T + c2w[:3, 3], nrm @ c2w[:3, :3].T


@pytest.mark.parametrize("encoding", ["camera", "view"])
def test_gbuffer_surface_is_the_packing_twin(encoding: str) -> None:
    rng = np.random.default_rng(5)
    g = combine([box((2, 2, 2), (0, 0, 0))], "kernels-box")
    cam = make_camera(g, eye=(3.0, 2.0, 4.0), target=(0, 0, 0), width=67, height=41)
    gbuffer = rng.integers(0, 256, (41, 67, 4), dtype=np.uint8)
    gbuffer[rng.random((41, 67)) < 0.3] = packing.BACKGROUND_TEXEL
    job = RenderJob("m", cam, "rtao", 8, 0.1, True, ("ao",), normal_encoding=encoding)
    mask, points, normals = gbuffer_surface(job, gbuffer)
    ref_mask, ref_points, ref_normals = _whole_image_surface(job, gbuffer)
    assert np.array_equal(mask, ref_mask) and 0 < mask.mean() < 1
    assert np.allclose(points, ref_points, rtol=0, atol=1e-12 * np.abs(ref_points).max())
    assert np.allclose(normals, ref_normals, rtol=0, atol=1e-12)
    # the compiled loop and its twin agree exactly
    word = gbuffer.view("<u4").reshape(41, 67)
    args = (word, rng.normal(size=67), rng.normal(size=41), 3.5, rng.normal(size=(3, 3)), rng.normal(size=3))
    table = rng.normal(size=(1 << 16, 3))
    out = [np.zeros((int(mask.sum()), 3)) for _ in range(4)]
    ray_kernels.surface_points(*args, table, 0.25, out[0], out[1])
    ray_kernels.surface_points_numpy(*args, table, 0.25, out[2], out[3])
    assert out[0].tobytes() == out[2].tobytes() and out[1].tobytes() == out[3].tobytes()


def test_thread_count_is_what_the_worker_sets_and_changes_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    from service.settings import available_cpus

    g = combine([box((4, 0.2, 4), (0, -0.1, 0)), box((1, 1, 1), (0, 0.5, 0))], "kernels-threads")
    tracer = rt.Tracer(g.vertices, g.faces)
    rng = np.random.default_rng(2)
    p = np.column_stack([rng.uniform(-2, 2, 20000), np.zeros(20000), rng.uniform(-2, 2, 20000)])
    n = np.tile([0.0, 1.0, 0.0], (20000, 1))
    monkeypatch.setattr(rt, "_THREADS", None)
    assert rt._workers() == available_cpus()
    results = []
    for threads in (1, 2, 3):
        rt.set_threads(threads)
        assert rt._workers() == threads
        results.append(tracer.ambient_occlusion(p, n, 0.8, 8, seed=3).tobytes())
    assert results[0] == results[1] == results[2]
    rt.set_threads(None)
    assert rt._workers() == available_cpus()


def _floor_and_box(name: str, width: int = 48, height: int = 40, radius: float = 0.4):
    g = combine([box((4, 0.2, 4), (0, -0.1, 0)), box((1, 1, 1), (0.3, 0.5, 0))], name)
    camera = make_camera(g, eye=(2.0, 2.0, 2.5), target=(0, 0.3, 0), width=width, height=height)
    mesh = MeshData(g.mesh_id, g.vertices, g.normals, g.faces)
    return g, camera, mesh


def test_rtao_pass_equals_tracing_the_rebuilt_surface(pipeline) -> None:
    """rtao = the phased trace at the G-buffer's rebuilt points, lifted along their normals, keyed by pixel
    index (without the rasterised surface: the fall back)."""
    g, camera, mesh = _floor_and_box("kernels-rtao")
    res = render(pipeline, g, camera, method="rtao", outputs=("ao",))
    job = RenderJob(g.mesh_id, camera, "rtao", 8, 0.4, True, ("ao",), mesh=mesh)
    tracers = TracerCache(2)
    got = rtao(tracers, job, res.gbuffer, mesh)
    lift = METHODS["rtao"].params["offset"] * 0.4 + camera.far / packing.DEPTH_LEVELS
    mask, points, normals = gbuffer_surface(job, res.gbuffer)
    direct, traced = phased_ao(tracers.get(mesh), mask, points + lift * normals, normals, 0.4, 8, 0)
    assert np.array_equal(got.ao[mask], direct) and np.all(got.ao[~mask] == 1) and got.rays == traced
    assert 0.2 < got.ao[mask].mean() < 1  # the box occludes the floor


@pytest.mark.parametrize("rays", [4, 8, 16, 32])
def test_the_phased_trace_skips_only_open_neighbourhoods(pipeline, rays: int) -> None:
    """cpu_methods.phased_ao: a pixel traced in both parts gets what one trace of its whole pattern gives,
    bit for bit; a pixel left after the first part is open (1), and so is every first part in its window;
    on a floor beside a box (radius 0.3: most of the floor is open), it traces fewer rays
    than one trace, and its AO stays next to one trace's."""
    g, camera, mesh = _floor_and_box("kernels-phased", 96, 80)
    res = render(pipeline, g, camera, method="gtao", outputs=("ao",))
    job = RenderJob(g.mesh_id, camera, "rtao", rays, 0.3, True, ("ao",), mesh=mesh)
    mask, points, normals = gbuffer_surface(job, res.gbuffer, 1e-3)
    tracer, ids = rt.Tracer(g.vertices, g.faces), np.flatnonzero(mask)
    phased, traced = phased_ao(tracer, mask, points, normals, 0.3, rays, 5)
    w = mask.shape[1]
    one = tracer.ambient_occlusion(points, normals, 0.3, rays, seed=5, point_ids=ids, grid_width=w)
    first_rays, side = phase_plan(rays)
    first = tracer.ambient_occlusion(
        points, normals, 0.3, rays, seed=5, point_ids=ids, part=(0, first_rays), grid_width=w
    )
    seen = np.zeros(mask.shape, bool)
    seen[mask] = first < 1
    # the window about each pixel, by brute force
    pad = side // 2
    padded = np.pad(seen, pad)
    window = np.zeros(mask.shape, bool)
    for dy in range(side):
        for dx in range(side):
            window |= padded[dy : dy + mask.shape[0], dx : dx + mask.shape[1]]
    need = window[mask]
    assert np.array_equal(phased[need], one[need])
    assert np.all(phased[~need] == 1) and np.all(first[~need] == 1)
    assert traced == len(ids) * first_rays + int(need.sum()) * (rays - first_rays)
    # measured: 17-24% of the pixels traced in both parts, 0.38-0.43 of one trace's rays
    assert 0.1 < need.mean() < 0.5 and traced < 0.6 * len(ids) * rays
    # a skipped pixel whose one trace saw an occluder: measured once in 4967 (16 rays, by 1/16)
    assert np.abs(phased - one).mean() < 1e-3


def test_phase_plans() -> None:
    """A quarter of the rays first, in a window of at least 96 first-part rays; under 4 rays, one part."""
    assert [phase_plan(n) for n in (1, 3, 4, 8, 16, 32, 64)] == [None, None, (1, 11), (2, 7), (4, 5), (8, 5), (16, 3)]


@pytest.mark.parametrize("orthographic", [False, True])
def test_depth_points_match_the_numpy_twin(orthographic: bool) -> None:
    rng = np.random.default_rng(7)
    word = rng.integers(0, 1 << 32, (37, 53), dtype=np.uint64).astype(np.uint32)
    word[rng.random((37, 53)) < 0.3] |= np.uint32(0xFFFF0000)  # background texels
    depth = rng.uniform(0.5, 9.0, (37, 53)).astype(np.float32)
    rot, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    code = rng.integers(0, 1 << 32, (37, 53), dtype=np.uint64).astype(np.uint32)
    args = (word, depth, code, rng.normal(size=53), rng.normal(size=37), orthographic, rot, rng.normal(size=3))
    m = int(np.count_nonzero(((word >> 8) & 0xFF00 | (word >> 24)) != 0xFFFF))
    a = [np.zeros((m, 3)), np.zeros((m, 3))]
    b = [np.zeros((m, 3)), np.zeros((m, 3))]
    ray_kernels.depth_points(*args, 1e-3, 0.01, *a)
    ray_kernels.depth_points_numpy(*args, 1e-3, 0.01, *b)
    assert all(x.tobytes() == y.tobytes() for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("encoding", ["camera", "view"])
def test_rtao_traces_from_the_rasterised_surface(pipeline, monkeypatch, encoding: str) -> None:
    """The points rtao starts from (cpu_methods.raster_points) lie on the mesh where a primary ray from the
    pixel centre meets it, and leave about that triangle's geometric normal turned to the camera."""
    from service.render import cpu_methods
    from service.scene.camera import pixel_rays_world

    g = combine([box((4, 0.2, 4), (0, -0.1, 0)), box((1, 1, 1), (0.3, 0.5, 0))], f"kernels-raster-{encoding}")
    camera = make_camera(g, eye=(2.0, 2.0, 2.5), target=(0, 0.3, 0), width=48, height=40)
    got: dict = {}
    real = pipeline.cpu_methods["rtao"]

    def spy(job, gbuf, mesh, raster=None, level=0):
        got.update(job=job, gbuf=gbuf.copy(), raster=raster)
        return real(job, gbuf, mesh, raster, level)

    monkeypatch.setitem(pipeline.cpu_methods, "rtao", spy)
    render(pipeline, g, camera, method="rtao", outputs=("ao",), normal_encoding=encoding)
    assert got["raster"] is not None
    mask, points, normals = cpu_methods.raster_points(got["job"], got["gbuf"], got["raster"], 0.0, 0.0)
    tracer = rt.Tracer(g.vertices, g.faces)
    origins, dirs = pixel_rays_world(camera)
    t, _, n = tracer.first_hit(origins[mask.ravel()], dirs[mask.ravel()])
    hit = np.isfinite(t)
    assert hit.mean() > 0.98
    unit = dirs[mask.ravel()] / np.linalg.norm(dirs[mask.ravel()], axis=1, keepdims=True)
    exact = origins[mask.ravel()] + t[:, None].astype(np.float64) * unit
    dist = np.linalg.norm(points - exact, axis=1)[hit]
    # float depth: measured 1.5e-7 far at most; a point rebuilt from the 16-bit code is off by up to half a
    # step, 7.6e-6 far
    assert dist.max() < 1e-6 * camera.far
    facing = np.where((np.einsum("ij,ij->i", n, unit) > 0)[:, None], -n, n)
    cos = np.einsum("ij,ij->i", normals[hit], facing[hit])
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.05  # the face normal, 2 x 16 bits


def test_unit_rows_match_the_numpy_twin() -> None:
    """The tracer's checks and unit normals in its chunks: NumPy's values bit for bit, and which input is bad."""
    rng = np.random.default_rng(11)
    points, normals = rng.normal(size=(400, 3)), rng.normal(size=(400, 3)) * rng.uniform(1e-3, 1e3, (400, 1))
    for bad_point, bad_normal, want in ((None, None, 0), (None, 7, 2), (9, None, 1), (9, 7, 1)):
        p, n = points.copy(), normals.copy()
        if bad_point is not None:
            p[bad_point, 1] = np.inf
        if bad_normal is not None:
            n[bad_normal] = 0.0
        got = [np.full((3, 400), np.nan) for _ in range(2)]
        halves = [ray_kernels.unit_rows(p, n, s, s + 200, got[0]) for s in (0, 200)]
        codes = [max(halves), ray_kernels.unit_rows_numpy(p, n, 0, 400, got[1])]
        assert codes == [want, want] and got[0].tobytes() == got[1].tobytes()
        assert np.allclose(np.linalg.norm(got[0][:, n.any(axis=1)], axis=0), 1)


@pytest.mark.parametrize("side", [1, 3, 5, 11])
def test_window_need_matches_the_numpy_twin(side: int) -> None:
    """The phased trace's decision against scipy's maximum_filter: odd shapes, windows wider than the image's
    edge, sparse and dense occluders."""
    rng = np.random.default_rng(side)
    for h, w, cover, occluded in ((37, 53, 0.7, 0.02), (8, 5, 1.0, 0.3), (64, 64, 0.5, 0.0), (3, 90, 0.9, 0.1)):
        mask = rng.random((h, w)) < cover
        first = np.where(rng.random(int(mask.sum())) < occluded, 0.5, 1.0).astype(np.float32)
        a, b = (np.full(mask.size, -1, np.int64) for _ in range(2))
        count = ray_kernels.window_need(mask, first, side, a)
        assert count == ray_kernels.window_need_numpy(mask, first, side, b)
        assert np.array_equal(a[:count], b[:count])
        assert (count == 0) == (not (first < 1).any())
