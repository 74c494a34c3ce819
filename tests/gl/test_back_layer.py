"""The back layer (shaders/gbuffer_back.frag) against Embree's second hit along each pixel ray, and what
ssrt, the method that reads it, gains from it: thin occluders stay thin and solids cast contact shadows."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from bench import reference_cache
from bench.harness import ao_of, eval_mask, job_for, metrics
from bench.scenes import bench_views
from service.render import packing
from service.render.job import MeshData, RenderJob
from service.render.raytrace import Tracer
from service.scene import camera as cm
from service.scene.samples import box, combine, sphere
from tests.conftest import make_camera


def _capture_back(pipeline, job: RenderJob, layer: str = "back") -> tuple[np.ndarray, np.ndarray]:
    """Render ``job`` and return (packed G-buffer, the depth codes (H, W) of a layer behind it, row 0 at the
    top): "back", or "back2" (the second peel)."""
    got: dict[str, np.ndarray] = {}
    original = pipeline._back_pass

    def capture(job_, gm, gtex, frame):
        layers = original(job_, gm, gtex, frame)
        h, w = job_.camera.height, job_.camera.width
        for name, tex in layers.items():
            raw = np.frombuffer(tex.read(alignment=1), dtype=np.uint8).reshape(h, w, 2)[::-1]
            got[name] = raw[..., 0].astype(np.int64) * 256 + raw[..., 1]
        return layers

    pipeline._back_pass = capture
    try:
        res = pipeline.render(job)
    finally:
        del pipeline._back_pass  # the instance attribute shadowed the method
    return res.gbuffer, got[layer]


def test_back_layer_is_the_second_surface_along_each_pixel_ray(pipeline) -> None:
    g = combine(
        [
            box((4, 0.2, 4), (0, -0.1, 0)),
            sphere(0.4, (-0.5, 0.4, 0), subdivisions=4),
            box((0.05, 0.8, 0.6), (0.6, 0.4, 0)),
        ],
        "back-layer",
    )
    camera = make_camera(g, eye=(0.3, 1.2, 2.2), target=(0, 0.3, 0), width=96, height=80)
    job = RenderJob(
        g.mesh_id, camera, "ssrt", 32, 0.4, False, ("ao",), mesh=MeshData(g.mesh_id, g.vertices, g.normals, g.faces)
    )
    gbuf, back = _capture_back(pipeline, job)
    # truth: the first hit, then the next one from just past it along the same ray
    tracer = Tracer(g.vertices, g.faces)
    o, d = cm.pixel_rays_world(camera)
    t1, tri1, _ = tracer.first_hit(o, d)
    hit = np.isfinite(t1)
    step = 1e-4
    t2 = np.full_like(t1, np.inf)
    t2[hit], _, _ = tracer.first_hit(o[hit] + (t1[hit] + step)[:, None] * d[hit], d[hit])
    t2[hit] += t1[hit] + step
    forward = -camera.camera_to_world[:3, 2]
    depth2 = (t2 * (d @ forward)).reshape(camera.height, camera.width)
    front = packing.unpack_mask(gbuf)
    # away from silhouettes and triangle edges, where GL and the ray may see different surfaces
    tri = tri1.reshape(camera.height, camera.width)
    inner = np.zeros_like(front)
    for t in np.unique(tri[tri >= 0]):
        inner |= ndimage.binary_erosion(tri == t, iterations=1)
    inner &= front & (tri >= 0)
    two = inner & np.isfinite(depth2)
    none = inner & ~np.isfinite(depth2)
    assert two.sum() > 1500 and none.sum() == 0  # every ray into a closed solid leaves it
    want = packing.depth_code(depth2[two], camera.far).astype(np.int64)
    diff = np.abs(back[two] - want)
    assert np.percentile(diff, 99) <= 1 and diff.max() <= 3, (np.percentile(diff, 99), diff.max())
    assert np.all(back[~front] == 65535)  # nothing in front, nothing behind


def test_second_peel_is_where_the_next_solid_begins(pipeline) -> None:
    """Two slabs one behind the other, seen head-on: the second peel holds the far slab's front face
    behind the near slab (where one back layer stops at the near slab's rear), and nothing where a ray
    passes only one slab or none."""
    g = combine([box((0.2, 1.0, 1.0), (0.0, 0.0, 0.0)), box((0.2, 2.0, 2.0), (1.0, 0.0, 0.0))], "two-slabs")
    camera = make_camera(g, eye=(-3.0, 0.0, 0.0), target=(0.0, 0.0, 0.0), fov=50.0, width=96, height=96)
    job = RenderJob(
        g.mesh_id, camera, "ssrt", 32, 0.4, False, ("ao",), mesh=MeshData(g.mesh_id, g.vertices, g.normals, g.faces)
    )
    gbuf, back2 = _capture_back(pipeline, job, "back2")
    _, back = _capture_back(pipeline, job)
    front = packing.unpack_code(gbuf).astype(np.int64)
    c = camera.height // 2, camera.width // 2
    step = camera.far / packing.DEPTH_LEVELS
    # centre: near slab [2.9, 3.1], then the far slab from 3.9
    assert (front[c] * step, back[c] * step) == (pytest.approx(2.9, abs=2 * step), pytest.approx(3.1, abs=2 * step))
    assert back2[c] * step == pytest.approx(3.9, abs=2 * step)
    # beside the near slab, the far slab is the first solid: its back, and nothing behind it
    side = c[0], 70  # NDC x 0.47: past the near slab (0.37), within the far one (0.55)
    assert front[side] * step == pytest.approx(3.9, abs=0.05) and back2[side] == 65535
    assert np.all(back2[~packing.unpack_mask(gbuf)] == 65535)


def test_thin_slab_is_thin_and_sphere_is_thick(pipeline) -> None:
    """The measured thickness, in world units, of the 5 cm slab seen head-on and of the sphere's middle."""
    g = combine([box((0.05, 1.0, 1.0), (0.0, 0.0, 0.0)), sphere(0.5, (1.5, 0.0, 0.0), subdivisions=5)], "thick-thin")
    camera = make_camera(g, eye=(-3.0, 0.0, 0.0), target=(0.0, 0.0, 0.0), fov=60.0, width=128, height=64)
    job = RenderJob(
        g.mesh_id, camera, "ssrt", 32, 0.4, False, ("ao",), mesh=MeshData(g.mesh_id, g.vertices, g.normals, g.faces)
    )
    gbuf, back = _capture_back(pipeline, job)
    front = packing.unpack_code(gbuf).astype(np.int64)
    c = camera.height // 2, camera.width // 2
    thick = (back[c] - front[c]) * camera.far / packing.DEPTH_LEVELS
    assert thick == pytest.approx(0.05, abs=2 * camera.far / packing.DEPTH_LEVELS)


def _score(pipeline, view: str, method: str, size: int = 128) -> float:
    (bv,) = bench_views(names=[view])
    job = job_for(bv, size, method)
    ref = reference_cache.reference(bv.scene.geometry, job.camera, bv.scene.radius, 256)
    res = pipeline.render(job)
    return metrics(ao_of(res), ref["ao"], eval_mask(res.gbuffer, ref, job.camera))["rmse"]


@pytest.mark.parametrize("view", ["sphere-floor/low", "slats/front"])
def test_measured_thickness_beats_the_heuristic_on_contacts_and_slats(pipeline, view: str) -> None:
    """The two cases a single depth layer cannot both get right (gtao's thickness 0.5 was tuned for the
    fence and loses the contact shadow): ssrt with the back layer gets both. Measured at 128x128, RMSE:
    sphere-floor gtao 0.104, ssrt 0.028; slats gtao 0.076, ssrt 0.046 (0.041 before the plane test of
    ao_ssrt.frag, which gained 0.5 dB on the training views at 256² and left slats/front there unchanged)."""
    ssrt, gtao = _score(pipeline, view, "ssrt"), _score(pipeline, view, "gtao")
    assert ssrt < 0.7 * gtao, (view, ssrt, gtao)
