"""Back faces of closed meshes culled in the G-buffer and its back layers (service/scene/solid.py,
GpuMesh.culled_faces): the same images as drawing every face, from outside a solid, inverted or not (ssrt's
peels included); every face drawn when the camera may be inside one; triangle indices (rtao) unchanged.
Open meshes closed by caps: culled too, and where a view ray may enter a hole (a cap shows in the occlusion
query) the culled faces are drawn as well: the same images from any side, a hole in view or not."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from service.render import gpu_mesh, packing
from service.render.job import MeshData, RenderJob
from service.scene import solid
from service.scene.mesh import geometry_from_arrays, load_mesh
from service.scene.samples import box
from tests.conftest import make_camera, project_mesh, shared_mesh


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


def _open_box():
    """A box with a square hole in its +z face (the face split into a ring of eight triangles round it)."""
    outer = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
    inner = 0.4 * outer
    v = [*(np.c_[outer, np.ones(4)]), *(np.c_[inner, np.ones(4)])]
    ring = []
    for i in range(4):
        j = (i + 1) % 4
        ring += [[i, j, 4 + j], [i, 4 + j, 4 + i]]  # counter-clockwise seen from +z (outside)
    b = trimesh.creation.box(extents=(2, 2, 2))
    keep = b.face_normals[:, 2] < 0.5  # every face but the two of +z
    faces = np.concatenate([np.array(ring), b.faces[keep] + 8])
    g = geometry_from_arrays(np.concatenate([np.array(v), b.vertices]), faces, normals="flat", mesh_id="cull-open-box")
    return g


def _holed_sphere():
    ball = trimesh.creation.icosphere(3)
    keep = ball.vertices[ball.faces].mean(axis=1)[:, 0] < 0.85  # a round hole about +x
    return geometry_from_arrays(ball.vertices, ball.faces[keep], normals="smooth", mesh_id="cull-holed-sphere")


def _same_as_every_face(pipeline, g, camera, method: str) -> tuple[int, int]:
    """Render culled and with every face; assert the same images; (layers checked, caps shown)."""
    culled = pipeline.render(_job(g, camera, method, True))
    gm = pipeline.meshes._gpu[g.mesh_id]
    checks, shown = gm.cap_checks, gm.caps_shown
    culled = pipeline.render(_job(g, camera, method, True))
    checks, shown = gm.cap_checks - checks, gm.caps_shown - shown
    full = pipeline.render(_job(g, camera, method, False))
    assert packing.unpack_mask(culled.gbuffer).mean() > 0.05
    np.testing.assert_array_equal(culled.gbuffer, full.gbuffer)
    np.testing.assert_array_equal(culled.ao, full.ao)  # rtao: the same triangle indices; ssrt: the same peels
    return checks, shown


@pytest.mark.parametrize("method", ["hemisphere", "rtao", "ssrt"])
def test_an_open_box_renders_the_same_culled_with_its_hole_in_view_or_not(pipeline, method: str) -> None:
    g = _open_box()
    assert g.solid.capped and g.solid.winding == 1
    into = make_camera(g, eye=(0.6, 0.8, 4.0), target=(0, 0, 0), width=64, height=64)  # sees in
    away = make_camera(g, eye=(0.6, 0.8, -4.0), target=(0, 0, 0), width=64, height=64)  # the hole behind
    above = make_camera(g, eye=(0.3, 4.0, 0.2), target=(0, 0, 0), up=(0, 0, -1), width=64, height=64)
    layers = 3 if method == "ssrt" else 1
    checks, shown = _same_as_every_face(pipeline, g, into, method)
    assert checks == layers and shown >= 1  # the G-buffer: the inside walls through the hole
    for cam in (away, above):
        assert pipeline.meshes._gpu[g.mesh_id].culled_faces(cam) == "back"
        checks, shown = _same_as_every_face(pipeline, g, cam, method)
        assert checks == layers and (shown == 0 if method != "ssrt" else shown <= 2)
    checks, shown = _same_as_every_face(pipeline, g, away, "hemisphere")
    assert (checks, shown) == (1, 0)  # the hole behind the box: culled, nothing drawn again


def test_without_the_second_draw_a_hole_in_view_would_show_the_wrong_surface(pipeline, monkeypatch) -> None:
    """The check that the tests above are not vacuous: seen through its hole, the culled box alone misses the
    inside walls (back faces)."""
    g = _open_box()
    into = make_camera(g, eye=(0.6, 0.8, 4.0), target=(0, 0, 0), width=64, height=64)
    monkeypatch.setattr(gpu_mesh.GpuMesh, "draw_rest", lambda *args, **kwargs: None)
    culled = pipeline.render(_job(g, into, "hemisphere", True))
    full = pipeline.render(_job(g, into, "hemisphere", False))
    assert (culled.gbuffer != full.gbuffer).any(axis=-1).sum() > 50


@pytest.mark.parametrize("method", ["hemisphere", "ssrt"])
def test_a_sphere_with_a_hole_renders_the_same_culled_from_every_side(pipeline, method: str) -> None:
    g = _holed_sphere()
    assert g.solid.capped
    for eye in [(4, 0.5, 0.3), (-4, 0.5, 0.3), (0.3, 4, 0.5), (0.5, -0.3, 4), (2.5, 2.5, 0)]:
        cam = make_camera(g, eye=eye, target=(0, 0, 0), width=48, height=48)
        _same_as_every_face(pipeline, g, cam, method)
    # Facing the hole the query fires; facing away it does not (the G-buffer alone).
    for eye, shows in [((4, 0.5, 0.3), 1), ((-4, 0.5, 0.3), 0)]:
        cam = make_camera(g, eye=eye, target=(0, 0, 0), width=48, height=48)
        assert _same_as_every_face(pipeline, g, cam, "hemisphere") == (1, shows)


def test_a_camera_inside_an_open_solid_or_at_its_hole_draws_every_face(pipeline) -> None:
    """From within the capped volume (the rays begin inside: no cap between them and a back face) or with
    the near plane through the hole, nothing is culled."""
    g = _holed_sphere()
    outside = make_camera(g, eye=(-4, 0, 0), target=(0, 0, 0))
    pipeline.render(_job(g, outside, "hemisphere", True))
    gm = pipeline.meshes._gpu[g.mesh_id]
    inside = make_camera(g, eye=(0.2, 0, 0), target=(-1, 0, 0), near=0.01, far=10)
    in_hole = make_camera(g, eye=(0.95, 0, 0), target=(-1, 0, 0), near=0.25, far=10)  # near plane x = 0.7
    assert gm.culled_faces(outside) == "back"
    assert gm.culled_faces(inside) is None and gm.culled_faces(in_hole) is None
    for cam in (inside, in_hole):
        res = pipeline.render(_job(g, cam, "hemisphere", True))
        full = pipeline.render(_job(g, cam, "hemisphere", False))
        np.testing.assert_array_equal(res.gbuffer, full.gbuffer)


def test_the_bunny_renders_as_every_face_culled_from_above_and_below(pipeline, monkeypatch) -> None:
    """Extra coverage (../shared/meshes): the Stanford bunny's holes are in its base; from above or the front
    no cap shows in the G-buffer, from below the query fires and the culled faces are drawn too. As for a
    closed mesh, a dense one may differ at a silhouette pixel or two: a back face by the silhouette edge
    covering a pixel centre the exact surface misses, nearer by extrapolation (spot, closed, no caps: 5
    pixels in 20 random 128² views; the bunny: 7 in 23). Without the second draw, hundreds differ."""
    g = load_mesh(shared_mesh("stanford-bunny.obj").read_bytes(), "stanford-bunny.obj")
    assert g.solid.capped
    c, d = (g.bounds[0] + g.bounds[1]) / 2, g.diagonal

    def differing(direction, **kw) -> tuple[int, int]:
        u = np.array(direction) / np.linalg.norm(direction)
        cam = make_camera(g, eye=c + 1.2 * d * u, target=c, up=(0, 0, 1) if abs(u[1]) > 0.9 else (0, 1, 0))
        culled = pipeline.render(_job(g, cam, "hemisphere", True))
        gm = pipeline.meshes._gpu[g.mesh_id]
        shown = gm.caps_shown
        culled = pipeline.render(_job(g, cam, "hemisphere", True))
        full = pipeline.render(_job(g, cam, "hemisphere", False))
        return int((culled.gbuffer != full.gbuffer).any(axis=-1).sum()), gm.caps_shown - shown

    assert differing((0.3, 1.0, 0.5)) == (0, 0)
    n, shown = differing((0.0, 0.1, 1.0))
    assert n <= 2 and shown == 0
    assert differing((0.2, -1.0, 0.4)) == (0, 1)
    monkeypatch.setattr(gpu_mesh.GpuMesh, "draw_rest", lambda *args, **kwargs: None)
    n, shown = differing((0.2, -1.0, 0.4))
    assert n > 100 and shown == 1


@pytest.mark.parametrize("method", ["hemisphere", "rtao", "ssrt"])
def test_open_solids_render_the_same_culled_in_orthographic_views(pipeline, method: str) -> None:
    from tests.gl.test_projections import _ortho_camera

    shown = 0
    for g in (_open_box(), _holed_sphere()):
        for eye in [(0.6, 0.8, 4.0), (4, 0.5, 0.3), (-4, 0.5, 0.3), (0.5, 0.8, -4)]:
            cam = _ortho_camera(g, eye, (0, 0, 0), 3.0)
            shown += _same_as_every_face(pipeline, g, cam, method)[1]
    assert shown >= 2  # the box's hole and the sphere's, faced
