"""Back faces of closed meshes culled in the G-buffer and its back layers (service/scene/solid.py,
GpuMesh.culled_faces): the same images as drawing every face, from outside a solid, inverted or not (ssrt's
peels included); every face drawn when the camera may be inside one; triangle indices (rtao) unchanged."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from service.render import packing
from service.render.job import MeshData, RenderJob
from service.scene import solid
from service.scene.mesh import geometry_from_arrays, load_mesh
from service.scene.samples import box
from tests.conftest import make_camera, project_mesh


def _job(g, camera, method: str, closed: bool) -> RenderJob:
    mesh = MeshData.of(g)
    if not closed:
        mesh = dataclasses.replace(mesh, solid=solid.NOT_SOLID, mesh_id=f"{g.mesh_id}:open")
    return RenderJob(mesh.mesh_id, camera, method, 16, 0.3, True, ("ao", "normal", "depth"), mesh=mesh)


def _spot(inverted: bool = False):
    g = load_mesh(project_mesh("spot.obj").read_bytes(), "spot.obj")
    faces = g.faces[:, ::-1] if inverted else g.faces
    return geometry_from_arrays(g.vertices, faces, normals="smooth", mesh_id=f"cull-spot-{inverted}")


@pytest.mark.parametrize("inverted", [False, True])
@pytest.mark.parametrize("method", ["hemisphere", "rtao", "ssrt"])
def test_a_solid_seen_from_outside_renders_the_same_culled(pipeline, inverted: bool, method: str) -> None:
    g = _spot(inverted)
    assert g.solid.winding == (-1 if inverted else 1)
    camera = make_camera(g, eye=(1.2, 0.8, 1.6), target=(0, 0.1, 0), width=96, height=96)
    culled, full = (pipeline.render(_job(g, camera, method, closed)) for closed in (True, False))
    gm = pipeline.meshes._gpu[g.mesh_id]
    assert gm.culled_faces(camera) == ("front" if inverted else "back")
    assert packing.unpack_mask(culled.gbuffer).mean() > 0.2
    np.testing.assert_array_equal(culled.gbuffer, full.gbuffer)
    np.testing.assert_array_equal(culled.ao, full.ao)  # rtao: the same triangle indices, the same rays


def test_every_face_is_drawn_from_inside_a_solid(pipeline) -> None:
    """A closed box seen from within (a room): its walls are back faces from there and must stay."""
    room = box((4, 3, 4), (0, 1.5, 0))
    g = geometry_from_arrays(room.vertices, room.faces, normals="flat", mesh_id="cull-room")
    assert g.solid.winding == 1
    camera = make_camera(g, eye=(0, 1.5, 1.5), target=(0, 1.5, -2), width=64, height=64, near=0.05, far=10)
    res = pipeline.render(_job(g, camera, "hemisphere", True))
    assert pipeline.meshes._gpu[g.mesh_id].culled_faces(camera) is None
    assert packing.unpack_mask(res.gbuffer).all()


def test_the_near_plane_meeting_a_solids_bounds_draws_every_face(pipeline) -> None:
    """Outside every solid but with the near rectangle inside one's bounds (a camera in a torus's hole at
    the near plane): not culled, conservatively."""
    ring = trimesh.creation.torus(1.0, 0.3, major_sections=32, minor_sections=12)
    g = geometry_from_arrays(ring.vertices, ring.faces, normals="smooth", mesh_id="cull-torus")
    assert g.solid.winding == 1
    inside_bounds = make_camera(g, eye=(0, 0, 0.1), target=(1, 0, 0.1), near=0.01, far=10)
    outside = make_camera(g, eye=(0, 0, 4), target=(0, 0, 0))
    pipeline.render(_job(g, outside, "hemisphere", True))
    gm = pipeline.meshes._gpu[g.mesh_id]
    assert gm.culled_faces(inside_bounds) is None
    assert gm.culled_faces(outside) == "back"
