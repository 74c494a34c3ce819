"""Which meshes bound solids (service/scene/solid.py): the edge test on welded vertices, the winding from the
signed volume of every piece, their bounds, and what a ground and a hidden ground keep of it."""

from __future__ import annotations

import numpy as np
import trimesh

from service.render.job import MeshData
from service.scene import ground, solid
from service.scene.mesh import geometry_from_arrays, load_mesh
from tests.conftest import project_mesh


def _find(m: trimesh.Trimesh) -> solid.Solid:
    return solid.find(np.asarray(m.vertices), np.asarray(m.faces))


def test_a_box_is_a_solid_wound_outwards_and_inverted_it_is_wound_inwards() -> None:
    b = trimesh.creation.box(extents=(1, 2, 3))
    s = _find(b)
    assert (s.winding, s.faces) == (1, 12)
    np.testing.assert_allclose(s.bounds, [[[-0.5, -1, -1.5], [0.5, 1, 1.5]]])
    inverted = solid.find(b.vertices, b.faces[:, ::-1])
    assert (inverted.winding, inverted.faces) == (-1, 12)


def test_split_vertices_are_welded_before_the_edge_test() -> None:
    """Crease normals split a cube's corners into copies; it is still closed."""
    b = trimesh.creation.box()
    b.unmerge_vertices()
    assert len(b.vertices) == 36
    assert _find(b).winding == 1
    g = geometry_from_arrays(trimesh.creation.box().vertices, trimesh.creation.box().faces, normals="flat")
    assert len(g.vertices) > 8 and g.solid.winding == 1


def test_open_flipped_doubled_and_mixed_meshes_are_not_solids() -> None:
    b = trimesh.creation.box()
    assert _find(trimesh.Trimesh(b.vertices, b.faces[1:], process=False)) is solid.NOT_SOLID  # a hole
    flipped = b.faces.copy()
    flipped[0] = flipped[0, ::-1]
    assert solid.find(b.vertices, flipped) is solid.NOT_SOLID  # one face against its neighbours
    sheet = np.array([[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]])  # a quad and its back: closed, no volume
    assert solid.find(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float), sheet) is solid.NOT_SOLID
    two = trimesh.util.concatenate([b, trimesh.creation.box().apply_translation((3, 0, 0))])
    s = _find(two)
    assert s.winding == 1 and len(s.bounds) == 2  # a bound per piece
    mixed = two.faces.copy()
    mixed[12:] = mixed[12:, ::-1]
    assert solid.find(two.vertices, mixed) is solid.NOT_SOLID  # pieces wound both ways


def test_spot_is_a_solid_and_a_ground_keeps_its_faces() -> None:
    g = load_mesh(project_mesh("spot.obj").read_bytes(), "spot.obj")
    assert g.solid.winding == 1 and g.solid.faces == g.triangles
    visible, hidden = ground.with_ground(g, ground.spec_from(None, (0, 1, 0), True), 0.2)
    assert hidden == 0 and visible.triangles == g.triangles + 2
    assert visible.solid.faces == g.triangles  # the ground's quad follows the solid faces, not culled
    assert MeshData.of(visible).solid.faces == g.triangles
    invisible, hidden = ground.with_ground(g, ground.spec_from(None, (0, 1, 0), False), 0.2)
    assert MeshData.of(invisible, hidden).solid.faces == g.triangles
