"""Bent normals (the mean unoccluded direction) from every method (issue 14): unit, the normal where
nothing occludes, bent away from a wall, and close to the ray-traced mean unoccluded direction."""

from __future__ import annotations

import numpy as np
import pytest

from service.render import images, packing
from service.render.job import MeshData, RenderJob
from service.render.methods import METHODS
from service.scene import views
from service.scene.mesh import geometry_from_arrays
from service.scene.samples import get_sample
from tests.conftest import render


def _bent_render(pipeline, g, camera, method: str, radius: float):
    meth = METHODS[method]
    return render(
        pipeline,
        g,
        camera,
        method,
        None,
        radius,
        meth.blurred,
        ("ao", "normal", "bent_normal", "position"),
        formats={"ao": "npy", "position": "npy"},
    )


METHODS_WITH_BENT = ["hemisphere", "hbao", "gtao", "ssrt", "rtao", "reference"]


@pytest.mark.parametrize("method", METHODS_WITH_BENT)
def test_bent_normal_is_the_normal_where_nothing_occludes(pipeline, method: str) -> None:
    # One tilted plane, nothing above it.
    v = np.array([[-30.0, -4, -30], [30, -4, -30], [30, 4, 30], [-30, 4, 30]])
    g = geometry_from_arrays(v, [[0, 1, 2], [0, 2, 3]], normals="flat")
    camera = views.build(views.CameraSpec.look_at((0.4, 2.5, 2.0), (0, 0.3, 0), fov_y_deg=40), g, 64, 48)
    res = _bent_render(pipeline, g, camera, method, 0.5)
    b, n = images.bent_normals(res), packing.unpack_normal(res.gbuffer)
    if method in ("reference", "rtao"):  # they shade with the exact geometric normal, not the G-buffer's 8 bits
        exact = g.normals[0] @ camera.view[:3, :3].T
        n = np.broadcast_to(exact * np.sign(exact @ n[0, 0]), n.shape)  # turned to the camera
    mask = packing.unpack_mask(res.gbuffer)
    assert mask.all() and np.allclose(np.linalg.norm(b, axis=-1), 1, atol=1e-5)
    angle = np.degrees(np.arccos(np.clip((b * n).sum(-1), -1, 1)))
    # Exact by construction for the ray methods (fp16 storage aside); the screen-space ones see tiny
    # horizons from the 8-bit normals and 16-bit depth.
    assert angle.max() < (0.1 if method in ("rtao", "reference") else 1.0)


@pytest.mark.parametrize("method", METHODS_WITH_BENT)
def test_bent_normal_bends_away_from_the_wall_in_a_crease(pipeline, method: str) -> None:
    s = get_sample("crease")  # floor y = 0, wall z = -2 facing +z
    camera = views.build(views.CameraSpec.look_at(s.eye, s.target, fov_y_deg=s.fov_y_deg), s.geometry, 96, 96)
    res = _bent_render(pipeline, s.geometry, camera, method, s.radius)
    b = images.bent_normals(res)
    mask = packing.unpack_mask(res.gbuffer)
    assert np.allclose(np.linalg.norm(b[mask], axis=-1), 1, atol=1e-5) and np.all(b[~mask] == 0)
    world = b @ camera.camera_to_world[:3, :3].T
    p = res.position
    near_wall = mask & (np.abs(p[..., 1]) < 1e-3) & (p[..., 2] > -2.0 + 0.02) & (p[..., 2] < -2.0 + 0.2)
    open_floor = mask & (np.abs(p[..., 1]) < 1e-3) & (p[..., 2] > -0.5)
    assert near_wall.sum() > 20 and open_floor.sum() > 20
    # On the floor by the wall the unoccluded directions lean away from it (+z); far from it, up.
    assert world[near_wall][:, 2].mean() > 0.15
    assert np.abs(world[open_floor][:, 2]).mean() < 0.05


def _crease_truth(pipeline, size: int):
    """The crease sample at size², its reference at 1024 rays, the reference's bent normals and its occluded
    pixels (AO < 0.9)."""
    s = get_sample("crease")
    camera = views.build(views.CameraSpec.look_at(s.eye, s.target, fov_y_deg=s.fov_y_deg), s.geometry, size, size)
    truth = render(
        pipeline, s.geometry, camera, "reference", 1024, s.radius, False, ("ao", "bent_normal"), formats={"ao": "npy"}
    )
    occluded = packing.unpack_mask(truth.gbuffer) & (truth.ao < 0.9)
    return s, camera, truth, images.bent_normals(truth), occluded


def test_bent_normals_against_the_ray_traced_mean_unoccluded_direction(pipeline) -> None:
    """The accuracy suite's check, small: crease sample, 96², against the reference's bent normals at 1024
    rays. Measured mean angle error over the occluded pixels (AO < 0.9): rtao 1.7°, gtao 5.5°, hbao
    6.0°, hemisphere 7.2°; the surface normal taken as the bent normal: 19.7° (bench/bent_normals.py)."""
    s, camera, truth, tb, occluded = _crease_truth(pipeline, 96)
    assert occluded.sum() > 300
    n_err = np.degrees(np.arccos(np.clip((packing.unpack_normal(truth.gbuffer) * tb).sum(-1), -1, 1)))[occluded].mean()
    assert n_err > 12
    bounds = {"rtao": 3.0, "gtao": 8.0, "hbao": 9.0, "hemisphere": 10.0}
    for method, bound in bounds.items():
        res = _bent_render(pipeline, s.geometry, camera, method, s.radius)
        err = np.degrees(np.arccos(np.clip((images.bent_normals(res) * tb).sum(-1), -1, 1)))[occluded].mean()
        assert err < bound, (method, err)
        assert err < 0.6 * n_err, (method, err, n_err)


def test_bent_normals_at_half_resolution_against_the_ray_traced_ones(pipeline) -> None:
    """Bent normals at half resolution (the default's, now that ao_resolution "half" serves them), against the
    same 1024-ray truth: rtao within a degree of its full-resolution error (measured on the crease sample at
    128²: 1.66° full, 2.29° half; on the built-in samples at 512², 1.34-1.60° half against 7.3-11.6° for
    hemisphere/high at full resolution, the default for bent normals before)."""
    s, camera, _, tb, occluded = _crease_truth(pipeline, 128)
    errors = []
    for scale in (1.0, 0.5):
        job = RenderJob(
            mesh_id=s.geometry.mesh_id,
            camera=camera,
            method="rtao",
            samples=16,
            radius=s.radius,
            blur=True,
            outputs=("ao", "normal", "bent_normal"),
            mesh=MeshData.of(s.geometry),
            formats={"ao": "npy"},
            ao_scale=scale,
        )
        res = pipeline.render(job)
        assert ("upsample" in res.timings_ms) == (scale < 1)
        b = images.bent_normals(res)
        assert np.allclose(np.linalg.norm(b[packing.unpack_mask(res.gbuffer)], axis=-1), 1, atol=1e-3)
        errors.append(float(np.degrees(np.arccos(np.clip((b * tb).sum(-1), -1, 1)))[occluded].mean()))
    assert errors[1] < errors[0] + 1.0 and errors[1] < 3.0, errors
