"""Levels of detail (service/render/lod.py): the density estimate against a rasterised count, the level a
view gets, what it costs in accuracy against the full mesh and the truth, caching, and what meta reports."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import trimesh

from service.render import lod, packing
from service.render.job import MeshData, RenderJob
from service.render.raytrace import Tracer, reference_ao
from service.scene.camera import pixel_rays_world
from service.scene.mesh import geometry_from_arrays
from service.scene.samples import box, combine
from tests.conftest import ao_float, make_camera, shared_mesh


def _dense_sphere_on_floor(subdivisions: int = 6):
    ball = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.5)  # 81920 faces at 6
    ball.apply_translation((0, 0.5, 0))
    floor = box((6, 0.1, 6), (0, -0.05, 0))
    parts = trimesh.util.concatenate([ball, floor])
    return geometry_from_arrays(parts.vertices, parts.faces, normals="smooth", mesh_id=f"lod-sphere-{subdivisions}")


def _job(g, camera, method: str = "hemisphere", use_lod: bool = True) -> RenderJob:
    return RenderJob(
        mesh_id=g.mesh_id,
        camera=camera,
        method=method,
        samples=16,
        radius=0.3,
        blur=True,
        outputs=("ao",),
        mesh=MeshData(g.mesh_id, g.vertices, g.normals, g.faces),
        lod=use_lod,
    )


def test_density_estimate_matches_the_rasterised_coverage(pipeline) -> None:
    """For a sphere, the median face's estimated pixels equal the pixels it covers per front-facing face."""
    ball = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    g = geometry_from_arrays(ball.vertices, ball.faces, normals="smooth", mesh_id="lod-ball")
    for distance, size in ((4.0, 128), (9.0, 96)):
        camera = make_camera(g, eye=(0, 0, distance), target=(0, 0, 0), width=size, height=size)
        res = pipeline.render(dataclasses.replace(_job(g, camera, use_lod=False), outputs=("depth",)))
        covered = packing.unpack_mask(res.gbuffer).sum()
        estimate, in_view = lod.pixels_per_triangle(lod.MeshLods(g.vertices, g.faces), camera)
        assert in_view == len(g.faces)
        assert estimate == pytest.approx(covered / (len(g.faces) / 2), rel=0.25)


def test_density_estimate_from_a_sample_of_faces(monkeypatch) -> None:
    """The estimate from ESTIMATE_FACES faces is the all-faces one within a few percent, on spheres of four
    face sizes side by side (a spread of areas, so the median is not the same for any sample); a close-up
    that frames too few sampled faces projects every face."""
    parts = [
        trimesh.creation.icosphere(subdivisions=sub, radius=r).apply_translation((x, 0, 0))
        for sub, r, x in ((5, 0.5, -2.0), (4, 0.5, -0.7), (5, 1.0, 0.7), (3, 0.3, 6.0))
    ]
    mesh = trimesh.util.concatenate(parts)
    g = geometry_from_arrays(mesh.vertices, mesh.faces, normals="smooth", mesh_id="lod-spread")
    assert len(g.faces) > 8 * lod.ESTIMATE_FACES
    lods = lod.MeshLods(g.vertices, g.faces)
    assert len(lods.face_sample()) == lod.ESTIMATE_FACES
    views = [((2, 1, 9), (2, 0, 0)), ((3, 2, 4), (0, 0, 0)), ((6, 0.1, 0.9), (6, 0, 0))]
    estimates = []
    for eye, target in views:
        camera = make_camera(g, eye=eye, target=target, width=256, height=256)
        sampled, n_sampled = lod.pixels_per_triangle(lods, camera)
        with monkeypatch.context() as mp:
            mp.setattr(lod, "ESTIMATE_FACES", len(g.faces))
            full_lods = lod.MeshLods(g.vertices, g.faces)
            full, n_full = lod.pixels_per_triangle(full_lods, camera)
        assert sampled == pytest.approx(full, rel=0.05) and n_sampled == pytest.approx(n_full, rel=0.05)
        estimates.append((sampled, full))
    assert estimates[-1][0] == estimates[-1][1]  # the close-up of the small sphere far right: all faces
    assert estimates[0][0] != estimates[0][1]  # the whole row: from the sample


def test_level_follows_the_density() -> None:
    g = _dense_sphere_on_floor()
    lods = lod.MeshLods(g.vertices, g.faces)
    assert lods.max_level() == int(np.floor(np.log2(len(g.faces) / lod.MIN_TRIANGLES)))
    near = make_camera(g, eye=(0, 0.6, 0.9), target=(0, 0.5, 0), width=512, height=512)
    far = make_camera(g, eye=(0, 2, 6), target=(0, 0.5, 0), width=128, height=128)
    level_near, ppt_near = lod.choose_level(lods, near)
    level_far, ppt_far = lod.choose_level(lods, far)
    assert ppt_near > lod.TARGET_PIXELS and level_near == 0
    assert ppt_far < lod.TARGET_PIXELS / 4 and level_far >= 2
    assert ppt_far * 2**level_far <= lod.TARGET_PIXELS < ppt_far * 2 ** (level_far + 1) or level_far == lods.max_level()
    # a light mesh is never decimated, however small it looks
    light = combine([box((1, 1, 1), (0, 0, 0))], "lod-light")
    assert lod.choose_level(lod.MeshLods(light.vertices, light.faces), far) == (0, pytest.approx(np.nan, nan_ok=True))


def test_levels_halve_and_keep_the_surface() -> None:
    g = _dense_sphere_on_floor(5)
    lods = lod.MeshLods(g.vertices, g.faces)
    for k in (1, 3):
        lv = lods.level(k)
        assert abs(lv.triangles - (len(g.faces) >> k)) <= 0.02 * (len(g.faces) >> k)
        assert lv.vertices.dtype == np.float32 and lv.faces.dtype == np.uint32
        assert np.allclose(np.linalg.norm(lv.normals, axis=1), 1, atol=1e-5)
        # the sphere's vertices stay on it (to a small fraction of a face's size)
        on_ball = lv.vertices[:, 1] > 0.01
        r = np.linalg.norm(lv.vertices[on_ball] - [0, 0.5, 0], axis=1)
        assert np.abs(r - 0.5).max() < 0.01
        assert lods.level(k) is lv  # built once


def test_a_huge_mesh_is_clustered_before_its_decimation(monkeypatch) -> None:
    """Past PRECLUSTER_FROM triangles a level's quadric decimation starts from a vertex clustering to about
    PRECLUSTER_RATIO x its triangles (its cost is its input's): the level has its triangles and stays on the
    surface as a direct one does (the threshold lowered so that the 82k-triangle sphere takes that path)."""
    g = _dense_sphere_on_floor()
    kept = []
    real = lod.cluster_vertices

    def spy(v, f, keep):
        out = real(v, f, keep)
        kept.append((len(f), len(out[1]), keep))
        return out

    monkeypatch.setattr(lod, "PRECLUSTER_FROM", 10_000)
    monkeypatch.setattr(lod, "cluster_vertices", spy)
    lv = lod.MeshLods(g.vertices, g.faces).level(4)
    ((before, after, keep),) = kept
    target = len(g.faces) >> 4
    assert keep == pytest.approx(lod.PRECLUSTER_RATIO * target / before)
    assert 0.6 * keep * before < after < 1.6 * keep * before  # the grid kept about what it was asked
    assert abs(lv.triangles - target) <= 0.02 * target
    on_ball = lv.vertices[:, 1] > 0.01
    r = np.linalg.norm(lv.vertices[on_ball] - [0, 0.5, 0], axis=1)
    assert np.abs(r - 0.5).max() < 0.01
    # no face repeats or collapses
    _, f = real(g.vertices.astype(np.float64), g.faces.astype(np.int64), 0.25)
    assert (f[:, 0] != f[:, 1]).all() and (f[:, 1] != f[:, 2]).all() and (f[:, 0] != f[:, 2]).all()
    assert len(np.unique(np.sort(f, axis=1), axis=0)) == len(f)


def test_clustering_keeps_each_faces_first_copy_in_order(monkeypatch) -> None:
    """The clustered faces are the input's, in its order, less the collapsed ones and every repeat of a
    vertex triple after its first (in any winding): with the triples packed in one int64 key, and with the
    row-wise unique kept for grids too large to pack, the same faces."""
    g = _dense_sphere_on_floor()
    v, f = g.vertices.astype(np.float64), g.faces.astype(np.int64)
    packed = lod.cluster_vertices(v, f, 0.1)
    monkeypatch.setattr(lod, "PACKED_TRIPLES_BELOW", 0)
    rows = lod.cluster_vertices(v, f, 0.1)
    assert np.array_equal(packed[0], rows[0]) and np.array_equal(packed[1], rows[1])
    # what the grid made of each input face, in order: the first of each triple kept, nothing else
    pos, faces = packed
    seen, expected = set(), []
    for tri in _grid_faces(v, f, 0.1, pos):
        key = tuple(sorted(tri))
        if len(set(tri)) == 3 and key not in seen:
            seen.add(key)
            expected.append(tri)
    assert np.array_equal(faces, np.array(expected))


def _grid_faces(v: np.ndarray, f: np.ndarray, keep: float, pos: np.ndarray) -> list[tuple[int, int, int]]:
    """Each input face's cluster triple, from the vertices' cells on cluster_vertices' grid, written out."""
    edge = np.linalg.norm(v[f[:, 1]] - v[f[:, 0]], axis=1).mean()
    q = np.floor((v - v.min(axis=0)) / (edge / np.sqrt(keep))).astype(np.int64)
    cells = {c: i for i, c in enumerate(sorted({tuple(r) for r in q}))}  # clusters in sorted cell order
    assert len(cells) == len(pos)
    vertex_cluster = np.array([cells[tuple(r)] for r in q])
    return [tuple(int(x) for x in vertex_cluster[t]) for t in f]


@pytest.mark.parametrize("method", ["hemisphere", "rtao"])
def test_lod_costs_little_accuracy_against_the_truth(pipeline, method: str) -> None:
    """A far view of an 82k-triangle sphere on a floor: the decimated level's AO is within 0.2 dB of the full
    mesh's against the ray-traced truth, and meta-level fields say what was drawn. rtao over a level traces
    its points by primary rays against the full mesh (cpu_methods.traced_points)."""
    g = _dense_sphere_on_floor()
    camera = make_camera(g, eye=(0.2, 1.6, 3.2), target=(0, 0.4, 0), width=128, height=128)
    full = pipeline.render(_job(g, camera, method, use_lod=False))
    low = pipeline.render(_job(g, camera, method))
    assert full.lod_level == 0 and full.lod_triangles == len(g.faces)
    assert low.lod_level >= 2 and low.lod_triangles < len(g.faces) / 3
    origins, dirs = pixel_rays_world(camera)
    truth = reference_ao(Tracer(g.vertices, g.faces), origins, dirs, 0.3, 128)["ao"].reshape(128, 128)
    mask = packing.unpack_mask(full.gbuffer) & packing.unpack_mask(low.gbuffer)

    def psnr(ao: np.ndarray) -> float:
        return float(-10 * np.log10(np.mean((ao[mask] - truth[mask]) ** 2)))

    assert psnr(ao_float(low)) > psnr(ao_float(full)) - 0.2
    # the silhouette moves by less than a pixel's worth of coverage
    m_full, m_low = packing.unpack_mask(full.gbuffer), packing.unpack_mask(low.gbuffer)
    assert (m_full != m_low).mean() < 0.01


def test_level_is_built_once_per_mesh(pipeline) -> None:
    g = _dense_sphere_on_floor(5)
    camera = make_camera(g, eye=(0.2, 1.6, 3.2), target=(0, 0.4, 0), width=96, height=96)
    first = pipeline.render(_job(g, camera))
    again = pipeline.render(_job(g, camera))
    assert first.lod_level > 0 and "lod" in first.timings_ms and "lod" not in again.timings_ms
    assert np.array_equal(first.ao, again.ao)


def test_meta_says_which_level_and_off_turns_it_off(client) -> None:
    # (82k triangles: the view picks level 5, past the default's lod.TRACED_MIN_LEVEL_HALF; the 20k-triangle
    # ball's coarsest level is 3)
    g = _dense_sphere_on_floor(6)
    obj = trimesh.Trimesh(g.vertices, g.faces, process=False).export(file_type="obj").encode()
    params = {"camera": {"eye": [0.2, 1.6, 3.2], "target": [0, 0.4, 0]}, "width": 96, "height": 96}
    metas = {}
    for mode in ("auto", "off"):
        r = client.post(
            "/v1/render/ao.png",
            files={"mesh": ("ball.obj", obj)},
            data={"params": json.dumps({**params, "lod": mode})},
        )
        assert r.status_code == 200, r.text
        metas[mode] = json.loads(r.headers["x-ssao-meta"])["lod"]
    assert metas["auto"]["level"] >= 1 and metas["auto"]["triangles"] < len(g.faces) / 2
    assert metas["auto"]["pixels_per_triangle"] < lod.TARGET_PIXELS
    assert metas["off"] == {"level": 0, "triangles": len(g.faces), "pixels_per_triangle": None}
    # rtao draws a level from TRACED_MIN_LEVEL on at full resolution (its points then come from primary rays
    # against the full mesh), the reference never: a far view (level >= 2) and one the density puts at level 1
    # (the 20k-triangle ball)
    g = _dense_sphere_on_floor(5)
    obj = trimesh.Trimesh(g.vertices, g.faces, process=False).export(file_type="obj").encode()
    lods = lod.MeshLods(g.vertices, g.faces)
    eyes = {}
    for d in np.geomspace(0.7, 8.0, 40):
        eye = (0.0, 0.4 + 0.5 * d, 0.9 * d)
        eyes.setdefault(
            lod.choose_level(lods, make_camera(g, eye=eye, target=(0, 0.4, 0), width=96, height=96))[0], eye
        )
    assert 1 in eyes and max(eyes) >= lod.TRACED_MIN_LEVEL, eyes
    for method, level in (("rtao", 1), ("rtao", max(eyes)), ("reference", max(eyes)), ("hemisphere", 1)):
        camera = {"eye": list(eyes[level]), "target": [0, 0.4, 0]}
        r = client.post(
            "/v1/render/ao.png",
            files={"mesh": ("ball.obj", obj)},
            data={"params": json.dumps({**params, "camera": camera, "method": method, "samples": 4})},
        )
        assert r.status_code == 200, r.text
        got = json.loads(r.headers["x-ssao-meta"])["lod"]["level"]
        drawn = level if method == "hemisphere" or (method == "rtao" and level >= lod.TRACED_MIN_LEVEL) else 0
        assert got == drawn, (method, level, got)


@pytest.mark.parametrize(
    ("method", "view", "level"), [("hemisphere", "front", 2), ("gtao", "front", 2), ("rtao", "back", 3)]
)
def test_lod_on_the_scanned_bunny_costs_at_most_0_2_db(pipeline, method: str, view: str, level: int) -> None:
    """The bunny on its floor at 256² (bench/limits.py's cases; extra coverage): the front view draws level 2
    (17k of 69k triangles), the back view level 3 (rtao draws one from lod.TRACED_MIN_LEVEL on), whose AO is
    within 0.2 dB of the full mesh's against the truth (measured +0.04 hemisphere, -0.05 gtao with the
    level's normals split at 10 degrees, -0.23 at the upload's 30; rtao, its points traced and its denoiser
    guided by the full mesh's surface, -0.03 at half resolution)."""
    from bench.harness import camera_for
    from bench.limits import _view

    shared_mesh("stanford-bunny.obj")
    bv = _view(f"stanford-bunny/{view}")
    g = bv.scene.geometry
    camera = camera_for(bv, 256)

    def job(use_lod: bool) -> RenderJob:
        return dataclasses.replace(_job(g, camera, method, use_lod), radius=bv.scene.radius, mesh=MeshData.of(g))

    full, low = pipeline.render(job(False)), pipeline.render(job(True))
    assert low.lod_level == level
    origins, dirs = pixel_rays_world(camera)
    truth = reference_ao(Tracer(g.vertices, g.faces), origins, dirs, bv.scene.radius, 128)["ao"].reshape(256, 256)
    mask = packing.unpack_mask(full.gbuffer) & packing.unpack_mask(low.gbuffer)

    def psnr(ao: np.ndarray) -> float:
        return float(-10 * np.log10(np.mean((ao[mask] - truth[mask]) ** 2)))

    assert psnr(ao_float(low)) > psnr(ao_float(full)) - 0.2
