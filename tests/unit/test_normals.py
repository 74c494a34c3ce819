"""Crease-angle normals: the compiled corner grouping against its NumPy twin, case by case."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from service.scene import normals, solid
from service.scene.normals import crease_normals, crease_normals_numpy, crease_normals_welded, weld
from tests.conftest import same_solid, shared_mesh

MESHES = Path(__file__).resolve().parents[2] / "meshes"


def _cone(segments: int) -> tuple[np.ndarray, np.ndarray]:
    """An open cone: its apex has `segments` corners (the compiled loop sorts fans past 32 corners another
    way), its rim is a boundary."""
    angle = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    v = np.c_[np.cos(angle), np.sin(angle), np.zeros(segments)]
    v = np.r_[v, [[0.0, 0.0, 0.3]]]
    i = np.arange(segments)
    return v, np.c_[i, (i + 1) % segments, np.full(segments, segments)]


def _fin() -> tuple[np.ndarray, np.ndarray]:
    """Three faces on one edge (non-manifold: a crease whatever the angle) and one face wound backwards."""
    v = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0.5], [-1, 0.1, 0.5], [0, 1, 0.5], [0.5, -1, 0.6]], float)
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [2, 1, 5]])
    return v, f


def _soup(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Every face with its own three vertices (an STL's layout): the weld must find the sharing again."""
    v = mesh.vertices[mesh.faces].reshape(-1, 3)
    return v, np.arange(len(v)).reshape(-1, 3)


def _cases() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(7)
    box = trimesh.creation.box()
    flipped = box.faces.copy()
    flipped[::3] = flipped[::3, ::-1]  # inconsistent winding: the normals still join across smooth edges
    sphere = trimesh.creation.icosphere(3)
    noisy = sphere.vertices + rng.normal(0, 0.02, sphere.vertices.shape)
    spot = trimesh.load(MESHES / "spot.obj", force="mesh", process=False)
    return {
        "box": (box.vertices, box.faces),
        "box-flipped": (box.vertices, flipped),
        "sphere-noisy": (noisy, sphere.faces),
        "sphere-soup": _soup(sphere),
        "cone-40": _cone(40),
        "cone-300": _cone(300),
        "fin": _fin(),
        "spot": (np.asarray(spot.vertices), np.asarray(spot.faces)),
        "random-soup": (rng.normal(size=(60, 3)).round(1), rng.integers(0, 60, (400, 3))),
    }


@pytest.mark.parametrize("name", list(_cases()))
@pytest.mark.parametrize("crease", [0.0, 30.0, 60.0, 180.0])
def test_compiled_crease_normals_are_the_twins(name: str, crease: float) -> None:
    v, f = _cases()[name]
    pos, normals, labels = crease_normals(v, f, crease)
    pos_ref, normals_ref, labels_ref = crease_normals_numpy(v, f, crease)
    assert np.array_equal(labels, labels_ref)  # the same groups, numbered the same
    assert np.array_equal(pos, pos_ref)
    # the corner angles' dot products are summed in another order than einsum's: last-bit differences
    np.testing.assert_allclose(normals, normals_ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", [*_cases(), "spot-unused-and-degenerate", "sphere-holed", "bunny"])
def test_the_weld_crease_normals_keep_is_the_one_weld_makes_of_their_result(name: str) -> None:
    """load_mesh hands solid.find the crease normals' weld rather than welding their result again: it must be
    the very arrays weld makes (the same numbering, so the same pieces, in the same order), here with unused
    and degenerate faces' vertices (welded first, then dropped) and on the bunny, whose holes are capped."""
    if name == "bunny":  # extra coverage
        m = trimesh.load(shared_mesh("stanford-bunny.obj"), force="mesh", process=False)
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
    elif name == "sphere-holed":  # two holes, capped
        m = trimesh.creation.icosphere(3)
        v, f = np.asarray(m.vertices), np.delete(np.asarray(m.faces), [0, 200], axis=0)
    elif name == "spot-unused-and-degenerate":
        v, f = _cases()["spot"]
        v = np.r_[v, [[9.0, 9.0, 9.0]], v[:5]]  # an unused vertex and copies of five others
        f = np.r_[f, [[0, 0, 1], [2, 3, 2]], len(v) - 5 + f[:40] % 5]
    else:
        v, f = _cases()[name]
    v = v.astype(np.float32).astype(np.float64)  # as load_mesh hands them over
    pos, _, faces, welded = crease_normals_welded(v, f, 30.0)
    assert welded is not None
    again = weld(pos.astype(np.float32).astype(np.float64), faces.astype(np.int64))
    assert np.array_equal(welded[0], again[0]) and np.array_equal(welded[1], again[1])
    out_v, out_f = pos.astype(np.float32), faces.astype(np.uint32)
    found = solid.find(out_v, out_f, welded)
    assert same_solid(found, solid.find(out_v, out_f))
    if name in ("sphere-holed", "bunny"):
        assert found.winding == 1 and found.capped


def test_a_weld_whose_hash_collides_keeps_no_weld(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where the hash collides weld sorts rows instead and numbers otherwise: nothing is kept, find welds."""
    key_of = normals.weld_hash
    monkeypatch.setattr(normals, "weld_hash", lambda v: (key_of(v)[0], np.zeros(len(v), np.uint64)))
    v, f = _cases()["box"]
    _, _, faces, welded = crease_normals_welded(np.asarray(v, float), f, 30.0)
    assert welded is None and len(faces) == 12


def test_crease_angle_splits_where_it_should() -> None:
    """The grouping itself, by counts: a box keeps 3 normals a corner below 90 degrees and 1 above; the cone's
    apex is one smooth vertex at 60 degrees (neighbouring faces meet at ~9 degrees) and 40 at 1 degree."""
    box = trimesh.creation.box()
    assert len(crease_normals(box.vertices, box.faces, 60.0)[0]) == 24
    assert len(crease_normals(box.vertices, box.faces, 91.0)[0]) == 8
    v, f = _cone(40)
    apex = len(v) - 1
    for crease, groups in ((60.0, 1), (1.0, 40)):
        pos, _, labels = crease_normals(v, f, crease)
        assert len(np.unique(labels[:, 2])) == groups
        assert np.array_equal(pos[labels[:, 2]], np.broadcast_to(v[apex], (40, 3)))


def test_compiled_face_cross_products_are_the_twins_bit_for_bit() -> None:
    """_face_cross (one compiled pass) against face_cross_numpy: the same operations in the same order, so
    the same bits; degenerate faces (area 0) included, as _face_normals drops them after."""
    from service.scene.normals import _face_cross, face_cross_numpy

    rng = np.random.default_rng(5)
    spot = trimesh.load(MESHES / "spot.obj", process=False)
    cases = [
        (np.asarray(spot.vertices, dtype=np.float64), np.asarray(spot.faces, dtype=np.int64)),
        (rng.normal(size=(500, 3)) * 1e3, rng.integers(0, 500, size=(2000, 3))),  # repeats: area 0
        (rng.normal(size=(50, 3)) * 1e-30, rng.integers(0, 50, size=(100, 3))),
    ]
    for v, f in cases:
        cross, area2 = np.empty((len(f), 3)), np.empty(len(f))
        _face_cross(v, f, cross, area2)
        want_cross, want_area2 = face_cross_numpy(v, f)
        assert np.array_equal(cross, want_cross) and np.array_equal(area2, want_area2)
    assert (area2 == 0).any()  # the random case's repeated corners
