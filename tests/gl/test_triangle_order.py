"""Triangles drawn in another order than the file's (service/render/draw_order.py) give the same images (rtao's
rays start from the same rasterised surface); so do the GPU copy's vertices in first-use order, and 16-bit
indices, against the mesh's own vertex order and 32-bit indices."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from service.render import draw_order, gpu_mesh
from service.render.job import MeshData, RenderJob
from service.scene.geometry import Geometry
from service.scene.mesh import geometry_from_arrays
from tests.conftest import make_camera


def _job(g: Geometry, method: str, mesh_id: str) -> RenderJob:
    """The torus seen from above one side, 96², all three outputs, under ``mesh_id`` (one GPU copy each)."""
    camera = make_camera(g, eye=(2.2, 1.6, 2.4), target=(0, 0, 0), width=96, height=96)
    mesh = dataclasses.replace(MeshData.of(g), mesh_id=mesh_id)
    return RenderJob(mesh_id, camera, method, 8, 0.4, True, ("ao", "normal", "depth"), mesh=mesh)


@pytest.mark.parametrize("method", ["rtao", "hemisphere", "ssrt"])
def test_a_reordered_mesh_renders_as_in_file_order(pipeline, monkeypatch, method: str) -> None:
    knot = trimesh.creation.torus(1.0, 0.35, major_sections=96, minor_sections=32)  # 6,144 faces
    rng = np.random.default_rng(3)
    faces = np.asarray(knot.faces)[rng.permutation(len(knot.faces))]  # scattered: the draw order sorts it
    g = geometry_from_arrays(np.asarray(knot.vertices), faces, normals="smooth", mesh_id=f"order-{method}")
    sorted_ = pipeline.render(_job(g, method, g.mesh_id))
    assert pipeline.meshes._gpu[g.mesh_id].reordered
    monkeypatch.setattr(draw_order, "MIN_SAVING", 10.0)  # the file's order from here on
    filed = pipeline.render(_job(g, method, g.mesh_id + ":file-order"))
    assert not pipeline.meshes._gpu[g.mesh_id + ":file-order"].reordered
    np.testing.assert_array_equal(sorted_.gbuffer, filed.gbuffer)
    np.testing.assert_array_equal(sorted_.ao, filed.ao)


@pytest.mark.parametrize("method", ["rtao", "hemisphere"])
def test_vertices_in_first_use_order_render_as_in_the_files_order(pipeline, monkeypatch, method: str) -> None:
    knot = trimesh.creation.torus(1.0, 0.35, major_sections=64, minor_sections=24)
    rng = np.random.default_rng(4)
    perm = rng.permutation(len(knot.vertices))  # vertices scattered: first use renumbers nearly all of them
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(len(perm))
    g = geometry_from_arrays(
        np.asarray(knot.vertices)[perm], inverse[np.asarray(knot.faces)], normals="smooth", mesh_id=f"vorder-{method}"
    )
    first_use = pipeline.render(_job(g, method, g.mesh_id))
    monkeypatch.setattr(draw_order, "vertex_order", lambda faces, n: np.arange(n))  # the mesh's own order
    own = pipeline.render(_job(g, method, g.mesh_id + ":own-order"))
    np.testing.assert_array_equal(first_use.gbuffer, own.gbuffer)
    np.testing.assert_array_equal(first_use.ao, own.ao)


def test_16_bit_indices_render_as_32_bit_ones(pipeline, monkeypatch) -> None:
    knot = trimesh.creation.torus(1.0, 0.35, major_sections=64, minor_sections=24)
    g = geometry_from_arrays(np.asarray(knot.vertices), np.asarray(knot.faces), normals="smooth", mesh_id="u16")
    short = pipeline.render(_job(g, "rtao", g.mesh_id))
    assert pipeline.meshes._gpu[g.mesh_id].index_size == 2
    monkeypatch.setattr(gpu_mesh, "SHORT_INDICES", 0)  # 32-bit indices from here on
    long = pipeline.render(_job(g, "rtao", g.mesh_id + ":u32"))
    assert pipeline.meshes._gpu[g.mesh_id + ":u32"].index_size == 4
    np.testing.assert_array_equal(short.gbuffer, long.gbuffer)
    np.testing.assert_array_equal(short.ao, long.ao)
