"""Which meshes bound solids (service/scene/solid.py): the edge test on welded vertices, the winding from the
signed volume of every piece, their bounds, and what a ground and a hidden ground keep of it; open meshes
closed by caps (ear-clipped rims, embedded, wound against the rim), and the holes that cannot be capped."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from service.render.job import MeshData
from service.scene import ground, solid
from service.scene import mesh as mesh_module
from service.scene.mesh import geometry_from_arrays, load_mesh
from tests.conftest import project_mesh, same_solid, shared_mesh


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


def test_flipped_doubled_and_mixed_meshes_are_not_solids() -> None:
    b = trimesh.creation.box()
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


def _capped_edges_pair(m_vertices: np.ndarray, m_faces: np.ndarray, s: solid.Solid) -> bool:
    """Mesh and caps as one surface: every directed edge (welded) run once, and its opposite once."""
    v = np.concatenate([np.asarray(m_vertices, np.float64), s.caps.reshape(-1, 3).astype(np.float64)])
    f = np.concatenate([np.asarray(m_faces), len(m_vertices) + np.arange(3 * len(s.caps)).reshape(-1, 3)])
    _, wf = solid.weld(v, f)
    a, b = wf.reshape(-1), np.roll(wf, -1, axis=1).reshape(-1)
    fw, bw = np.sort(a * len(v) + b), np.sort(b * len(v) + a)
    return bool(np.all(fw[1:] != fw[:-1]) and np.array_equal(fw, bw))


def test_an_open_box_and_a_sphere_with_a_hole_are_closed_by_caps_wound_against_their_rims() -> None:
    b = trimesh.creation.box()
    s = solid.find(b.vertices, b.faces[1:])  # one triangle missing: a three-edge rim
    assert (s.winding, s.faces, len(s.caps)) == (1, 11, 1) and s.capped
    assert _capped_edges_pair(b.vertices, b.faces[1:], s)
    ball = trimesh.creation.icosphere(3)
    keep = ball.vertices[ball.faces].mean(axis=1)[:, 2] < 0.8  # a round hole about +z
    s = solid.find(ball.vertices, ball.faces[keep])
    rim = len(trimesh.Trimesh(ball.vertices, ball.faces[keep]).outline().entities[0].points) - 1
    assert s.winding == 1 and len(s.caps) == rim - 2 and (s.cap_piece == 0).all()  # ear clipping: K-2
    assert _capped_edges_pair(ball.vertices, ball.faces[keep], s)
    # The caps lie within the piece's bounds (their corners are the rim's own vertices).
    assert (s.caps >= s.bounds[0, 0] - 1e-6).all() and (s.caps <= s.bounds[0, 1] + 1e-6).all()
    inverted = solid.find(ball.vertices, ball.faces[keep][:, ::-1])
    assert inverted.winding == -1 and len(inverted.caps) == len(s.caps)
    assert _capped_edges_pair(ball.vertices, ball.faces[keep][:, ::-1], inverted)
    # Caps are made only for an open mesh: a closed one has none.
    assert not solid.find(ball.vertices, ball.faces).capped


def test_a_concave_rim_is_capped_by_ear_clipping_and_a_folded_one_is_not() -> None:
    """An L-shaped rim (not a star about its centroid: a fan would fold over) is clipped into ears all
    wound one way; a rim that crosses itself seen along its normal (a figure eight) is refused."""
    ell = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], float)
    pos = np.c_[ell, np.zeros(len(ell))]
    tri = solid._cap(pos, np.arange(len(ell)))
    assert tri is not None and len(tri) == 4
    p = pos[tri]
    normals = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    assert (normals[:, 2] > 0).all()  # every ear wound as the rim
    np.testing.assert_allclose(0.5 * normals[:, 2].sum(), 3.0)  # the L's area, covered once
    eight = np.array([[0, 0, 0], [1, 1, 0], [1, 0, 0], [0, 1, 0]], float)
    assert solid._cap(eight, np.arange(4)) is None


def test_holes_that_cannot_be_capped_leave_the_mesh_open(monkeypatch) -> None:
    """Two holes meeting at one corner (no simple rim), a sheet (capped, it encloses no volume), and a hole
    a part of the same piece passes through (a cap that is not embedded: rays could reach a back face
    without crossing it)."""
    b = trimesh.creation.box()
    corner = np.flatnonzero((b.faces == 0).any(axis=1))
    pair = [i for i in corner for j in corner if i < j and len(set(b.faces[i]) & set(b.faces[j])) == 1]
    assert pair
    j = next(j for j in corner if len(set(b.faces[pair[0]]) & set(b.faces[j])) == 1)
    assert solid.find(b.vertices, np.delete(b.faces, [pair[0], j], axis=0)) is solid.NOT_SOLID
    quad = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 0]], float)
    fan = np.array([[4, 0, 1], [4, 1, 2], [4, 2, 3], [4, 3, 0]])
    assert solid.find(quad, fan) is solid.NOT_SOLID
    tube = trimesh.creation.cylinder(radius=1.0, height=2.0, sections=16)
    side = np.abs(tube.face_normals[:, 2]) < 0.5
    stick = trimesh.creation.box(extents=(0.2, 0.2, 4.0))
    joined = trimesh.util.concatenate([trimesh.Trimesh(tube.vertices, tube.faces[side]), stick])
    open_tube = solid.find(tube.vertices, tube.faces[side])
    assert open_tube.winding == 1 and len(open_tube.caps) == 2 * (16 - 2)
    pierced = _pierced_tube()
    assert solid.find(*pierced) is solid.NOT_SOLID
    monkeypatch.setattr(solid, "_caps_cross", lambda *args: False)
    assert solid.find(*pierced).capped  # refused for the crossing alone
    monkeypatch.undo()
    # Another piece through a cap is no matter (the winding argument is per piece): a stick through the
    # open tube, the tube capped.
    s = solid.find(joined.vertices, joined.faces)
    assert s.winding == 1 and len(s.bounds) == 2 and len(s.caps) == 28


def test_a_rim_longer_than_a_cap_may_be_leaves_the_mesh_open(monkeypatch) -> None:
    """A tube whose open ends have MAX_CAP_LOOP edges is capped; one more edge and it stays open, answered
    before the connected pieces are looked for (they were a quarter of a 1.1M-triangle scan's 1.3 s)."""
    sections = solid.MAX_CAP_LOOP
    for n, capped in ((sections, True), (sections + 1, False)):
        tube = trimesh.creation.cylinder(radius=1.0, height=2.0, sections=n)
        side = tube.faces[np.abs(tube.face_normals[:, 2]) < 0.5]
        s = solid.find(tube.vertices, side)
        assert s.capped is capped and (s.winding == 1) is capped
        if not capped:
            monkeypatch.setattr(solid, "connected_components", lambda *a, **k: pytest.fail("pieces sought"))
            assert solid.find(tube.vertices, side) is solid.NOT_SOLID


def _pierced_tube() -> tuple[np.ndarray, np.ndarray]:
    """A tube open at both ends with one vertex of its top rim pulled down through the bottom opening: one
    connected, consistently wound piece whose own faces cross its caps."""
    tube = trimesh.creation.cylinder(radius=1.0, height=2.0, sections=16)
    side = tube.faces[np.abs(tube.face_normals[:, 2]) < 0.5]
    v = np.asarray(tube.vertices, float).copy()
    top = np.flatnonzero(np.isclose(v[:, 2], 1.0))
    v[top[0]] = (0.0, 0.0, -1.5)
    return v, side


def test_the_bunny_is_closed_by_five_caps() -> None:
    """Extra coverage (../shared/meshes): the Stanford bunny's five holes in its base (223 rim edges: 213
    cap triangles), three of them not stars about their centroids."""
    g = load_mesh(shared_mesh("stanford-bunny.obj").read_bytes(), "stanford-bunny.obj")
    s = g.solid
    assert s.winding == 1 and s.faces == g.triangles and len(s.caps) == 213 and len(s.bounds) == 1
    assert _capped_edges_pair(g.vertices, g.faces, s)
    # The caps sit in the base: the bottom fifth of the bunny's height.
    lo, hi = s.bounds[0]
    assert (s.caps[..., 1] <= lo[1] + 0.2 * (hi[1] - lo[1])).all()


def test_a_level_with_a_folded_fin_is_a_solid_with_the_fin_moved_last() -> None:
    """Decimation can fold a fin (a face and its reverse: the bunny at 1/4 of its triangles has one): no
    solid as it is, but a level's face order is free, so the fin goes last and the rest is culled."""
    ball = trimesh.creation.icosphere(2)
    v = np.concatenate([ball.vertices, [[0.0, 0.0, 1.6]]])  # a fin standing out of the sphere
    e = ball.faces[0][:2]
    fin = np.array([[e[0], e[1], len(v) - 1], [e[1], e[0], len(v) - 1]])
    faces = np.concatenate([fin[:1], ball.faces, fin[1:]])
    assert solid.find(v, faces) is solid.NOT_SOLID  # the fin's edge is run three times
    reordered, s = solid.find_reordered(v, faces)
    assert s.winding == 1 and s.faces == len(ball.faces) and not s.capped
    np.testing.assert_array_equal(reordered[: s.faces], ball.faces)  # the others first, in their order
    np.testing.assert_array_equal(reordered[s.faces :], fin)
    closed, same = solid.find_reordered(ball.vertices, ball.faces)
    assert closed is ball.faces or np.array_equal(closed, ball.faces)
    assert same.faces == len(ball.faces)


def test_the_rims_merge_is_setdiff_on_sorted_keys() -> None:
    """solid._missing (one compiled merge of two sorted arrays) against np.setdiff1d, its twin."""
    rng = np.random.default_rng(3)
    cases = [(np.arange(0), np.arange(5)), (np.arange(5), np.arange(0)), (np.arange(6), np.arange(6))]
    for n, m, top in ((1000, 1000, 1500), (5000, 200, 10**9), (200, 5000, 4000), (1, 1, 2)):
        a = np.unique(rng.integers(0, top, size=n))
        b = np.unique(rng.integers(0, top, size=m))
        cases.append((a, b))
    for a, b in cases:
        a, b = a.astype(np.int64), b.astype(np.int64)
        assert np.array_equal(solid._missing(a, b), np.setdiff1d(a, b, assume_unique=True)), (len(a), len(b))


def _holed_sphere() -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(3)
    return trimesh.Trimesh(m.vertices, np.delete(m.faces, [0, 200], axis=0), process=False)


def _parts(case: str) -> list[tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
    """A file's parts as the parsers give them (vertices, faces, the file's normals or None)."""
    sphere, box = _holed_sphere(), trimesh.creation.box()
    bare = (np.asarray(sphere.vertices), np.asarray(sphere.faces), None)
    moved = (np.asarray(box.vertices) + np.array([3.0, 0.0, 0.0]), np.asarray(box.faces))
    return {
        "holed": [bare],
        "two-bare": [bare, (*moved, None)],  # one crease block of two parts
        "own-and-bare": [(*moved, np.asarray(box.vertex_normals)), bare],  # a block of each
    }[case]


@pytest.mark.parametrize("case", ["holed", "two-bare", "own-and-bare", "spot-obj", "holed-stl"])
def test_load_mesh_finds_the_solid_that_find_finds_on_its_arrays(case: str) -> None:
    """load_mesh hands find the crease normals' weld when they made the whole mesh (normals.
    crease_normals_welded): the solid is the one find makes welding the mesh itself, whichever blocks it has."""
    if case == "spot-obj":
        g = load_mesh(project_mesh("spot.obj").read_bytes(), "spot.obj")
    elif case == "holed-stl":
        g = load_mesh(_holed_sphere().export(file_type="stl"), "holed.stl")
    else:
        g = mesh_module._build(_parts(case), "smooth", 30.0, "id", case)
    a = g.solid_hint
    assert a is not None and same_solid(a, solid.find(g.vertices, g.faces))
    if case != "spot-obj":
        assert a.winding == 1 and a.capped
