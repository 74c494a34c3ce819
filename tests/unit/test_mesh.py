"""Mesh intake: every format, scene flattening, normals, content ids, real meshes, bad input."""

from __future__ import annotations

import builtins
import io
import json
import os
import struct

import numpy as np
import pytest
import trimesh

from service.scene.mesh import (
    FORMATS,
    Geometry,
    MeshError,
    content_id,
    detect_format,
    geometry_from_arrays,
    load_mesh,
)

try:
    from corpus import BAD_MESHES, GOOD_MESHES, noise  # type: ignore[no-redef]
except ImportError:  # tests/ imported as a package
    from tests.corpus import BAD_MESHES, GOOD_MESHES, noise

# The project's meshes/ (spot ships there), then ../shared/meshes beside the checkout: extra coverage (a case
# whose file is in neither skips, saying so).
_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MESH_DIRS = (os.path.join(_ROOT, "meshes"), os.path.join(_ROOT, "..", "shared", "meshes"))
REAL_MESHES = {  # name: triangles after fan-triangulating polygons
    "stanford-bunny": 69451,
    "spot": 5856,
    "teapot": 6320,
    "fandisk": 12946,
    "rocker-arm": 20088,
    "suzanne": 968,
}


def _b(x) -> bytes:
    return x.encode() if isinstance(x, str) else bytes(x)


def export_all(mesh: trimesh.Trimesh) -> dict[str, tuple[str, bytes]]:
    """case -> (filename, bytes) through trimesh's own exporters, all in memory. Exporters write
    vertex normals whenever the mesh has computed them, so be explicit where that matters."""
    ex = trimesh.exchange
    return {
        "obj": ("m.obj", _b(ex.obj.export_obj(mesh, include_normals=False))),
        "obj_vn": ("m.obj", _b(ex.obj.export_obj(mesh, include_normals=True))),
        "ply_ascii": ("m.ply", _b(ex.ply.export_ply(mesh, encoding="ascii", vertex_normal=False))),
        "ply_binary": ("m.ply", _b(ex.ply.export_ply(mesh, encoding="binary", vertex_normal=False))),
        "stl_ascii": ("m.stl", _b(ex.stl.export_stl_ascii(mesh))),
        "stl_binary": ("m.stl", _b(ex.stl.export_stl(mesh))),
        "off": ("m.off", _b(ex.off.export_off(mesh))),
        "glb": ("m.glb", _b(trimesh.Scene(mesh).export(file_type="glb"))),
        "gltf": (
            "m.gltf",
            _b(trimesh.Scene(mesh).export(file_type="gltf", embed_buffers=True)["model.gltf"]),
        ),
    }


BOX = trimesh.creation.box(extents=(2.0, 1.0, 0.5))
SPHERE = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
SHAPES = {"box": BOX, "sphere": SPHERE}
EXPORTS = {name: export_all(m) for name, m in SHAPES.items()}
CASES = list(EXPORTS["box"])


def face_normals_of(g: Geometry) -> np.ndarray:
    v = g.vertices.astype(np.float64)[g.faces.astype(np.int64)]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def assert_valid(g: Geometry) -> None:
    assert g.vertices.dtype == np.float32 and g.vertices.ndim == 2 and g.vertices.shape[1] == 3
    assert g.normals.dtype == np.float32 and g.normals.shape == g.vertices.shape
    assert g.faces.dtype == np.uint32 and g.faces.ndim == 2 and g.faces.shape[1] == 3
    assert g.bounds.dtype == np.float64 and g.bounds.shape == (2, 3)
    assert np.isfinite(g.vertices).all() and np.isfinite(g.normals).all()
    np.testing.assert_allclose(np.linalg.norm(g.normals, axis=1), 1.0, atol=1e-5)
    assert int(g.faces.max()) < len(g.vertices)
    np.testing.assert_array_equal(g.bounds, [g.vertices.min(axis=0), g.vertices.max(axis=0)])


def assert_flat(g: Geometry, atol: float = 1e-5) -> None:
    fn = face_normals_of(g)
    for k in range(3):
        np.testing.assert_allclose(g.normals[g.faces[:, k]], fn, atol=atol)


# --------------------------------------------------------------------------------------------------
# formats
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", list(SHAPES))
@pytest.mark.parametrize("case", CASES)
def test_every_format_round_trips(shape, case):
    filename, data = EXPORTS[shape][case]
    fmt = case.split("_")[0]
    assert detect_format(data, filename) == fmt
    assert detect_format(data, None) == fmt  # the content alone is enough
    g = load_mesh(data, filename)
    assert_valid(g)
    src = SHAPES[shape]
    assert g.triangles == len(src.faces)
    np.testing.assert_allclose(g.bounds, src.bounds, atol=1e-6)


def test_formats_constant():
    assert FORMATS == ("obj", "ply", "stl", "off", "glb", "gltf")


@pytest.mark.parametrize("fmt", ["glb", "gltf"])
def test_scene_node_transforms_are_applied(fmt):
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(), node_name="a", geom_name="a")
    moved = trimesh.transformations.translation_matrix([10.0, 0.0, 0.0])
    scene.add_geometry(trimesh.creation.box(), node_name="b", geom_name="b", transform=moved)
    data = scene.export(file_type="glb") if fmt == "glb" else scene.export(file_type=fmt, embed_buffers=True)
    data = _b(data if fmt == "glb" else data["model.gltf"])
    g = load_mesh(data, f"scene.{fmt}")
    assert g.triangles == 24
    np.testing.assert_allclose(g.bounds, [[-0.5, -0.5, -0.5], [10.5, 0.5, 0.5]], atol=1e-6)


def test_instanced_geometry_counts_once_per_node():
    scene = trimesh.Scene()
    box = trimesh.creation.box()
    for i in range(3):
        scene.add_geometry(box, geom_name="box", transform=trimesh.transformations.translation_matrix([0, 0, 3 * i]))
    g = load_mesh(_b(scene.export(file_type="glb")), "inst.glb")
    assert g.triangles == 36
    assert g.bounds[1, 2] == pytest.approx(6.5)


@pytest.mark.parametrize("normals", ["auto", "smooth", "flat"])
def test_rotation_and_mirror_keep_normals_consistent_with_winding(normals):
    scene = trimesh.Scene()
    rot = trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])
    mirror = np.diag([-1.0, 2.0, 1.0, 1.0])
    scene.add_geometry(SPHERE, geom_name="s1", transform=rot)
    scene.add_geometry(SPHERE, geom_name="s2", transform=mirror @ trimesh.transformations.translation_matrix([9, 0, 0]))
    g = load_mesh(_b(scene.export(file_type="glb")), "s.glb", normals=normals)
    assert_valid(g)
    fn = face_normals_of(g)
    for k in range(3):  # vertex normals agree with the (outward) geometric face normal
        assert ((g.normals[g.faces[:, k]] * fn).sum(axis=1) > 0.5).all()
    # the mirrored copy is centred at x = -9 (translated, then mirrored)
    centre = g.vertices.astype(np.float64) - np.where(g.vertices[:, :1] < -4, [-9.0, 0, 0], [0.0, 0, 0])
    assert (((fn * centre[g.faces[:, 0]]).sum(axis=1)) > 0).all()  # still pointing outwards


# --------------------------------------------------------------------------------------------------
# normals
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", ["obj", "ply_binary", "stl_binary", "stl_ascii", "off"])
@pytest.mark.parametrize("normals", ["auto", "smooth"])
def test_box_without_file_normals_keeps_flat_faces(case, normals):
    filename, data = EXPORTS["box"][case]
    g = load_mesh(data, filename, normals=normals)
    assert_flat(g)
    assert len(g.vertices) == 24  # 8 corners x 3 faces meeting there


@pytest.mark.parametrize("normals", ["auto", "smooth"])
def test_box_from_arrays_keeps_flat_faces(normals):
    g = geometry_from_arrays(BOX.vertices, BOX.faces, normals=normals)
    assert_flat(g)


@pytest.mark.parametrize("case", ["obj", "ply_binary", "stl_binary", "off", "glb"])
def test_sphere_stays_smooth(case):
    filename, data = EXPORTS["sphere"][case]
    g = load_mesh(data, filename, normals="smooth")
    radial = g.vertices / np.linalg.norm(g.vertices, axis=1, keepdims=True)
    assert (g.normals * radial).sum(axis=1).min() > 0.99
    assert len(g.vertices) == len(SPHERE.vertices)  # welded back even from STL triangle soup


def test_crease_angle_controls_splitting():
    # icosphere(3) neighbours meet at ~5 degrees: a 2 degree crease angle splits every edge
    faceted = geometry_from_arrays(SPHERE.vertices, SPHERE.faces, normals="smooth", crease_angle_deg=2.0)
    assert_flat(faceted)
    smooth = geometry_from_arrays(SPHERE.vertices, SPHERE.faces, normals="smooth", crease_angle_deg=30.0)
    assert len(smooth.vertices) == len(SPHERE.vertices)
    # 180 degrees smooths even a box into one normal per corner
    box = geometry_from_arrays(BOX.vertices, BOX.faces, normals="smooth", crease_angle_deg=180.0)
    assert len(box.vertices) == 8
    np.testing.assert_allclose(np.abs(box.normals), 1 / np.sqrt(3), atol=1e-6)


@pytest.mark.parametrize("shape", list(SHAPES))
def test_flat_gives_face_normals(shape):
    filename, data = EXPORTS[shape]["obj"]
    g = load_mesh(data, filename, normals="flat")
    assert len(g.vertices) == 3 * g.triangles
    assert_flat(g)


def test_obj_vn_kept_in_auto():
    tilted = np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0)
    data = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 1 2 3\nf 1//1 2//1 3//1\n"
    auto = load_mesh(data, "t.obj")
    np.testing.assert_allclose(auto.normals, np.tile(tilted, (3, 1)), atol=1e-6)
    smooth = load_mesh(data, "t.obj", normals="smooth")
    np.testing.assert_allclose(smooth.normals, np.tile([0, 0, 1.0], (3, 1)), atol=1e-6)


def test_obj_vn_splits_vertices_where_normals_differ():
    # one shared vertex position, two different normals: auto keeps both copies
    data = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvn 0 0 1\nvn 1 0 0\nf 1//1 2//1 3//1\nf 1//2 3//2 4//2\n"
    g = load_mesh(data, "split.obj")
    at_origin = np.flatnonzero((g.vertices == 0).all(axis=1))
    assert len(at_origin) == 2
    assert {tuple(np.round(g.normals[i], 6)) for i in at_origin} == {(0, 0, 1), (1, 0, 0)}


@pytest.mark.parametrize(
    "case,expect_file_normals",
    [
        ("obj_vn", True),
        ("ply_normals", True),
        ("glb", True),
        ("gltf", True),
        ("obj", False),
        ("off", False),
        ("stl_binary", False),
    ],
)
def test_auto_uses_file_normals_exactly_when_present(case, expect_file_normals):
    # trimesh's exporters write averaged per-vertex normals for a box (8 shared corners): when the
    # file carries them `auto` must keep them (a rounded-looking box); otherwise faces stay flat
    if case == "ply_normals":
        data, filename = _b(trimesh.exchange.ply.export_ply(BOX, vertex_normal=True)), "b.ply"
    else:
        filename, data = EXPORTS["box"][case]
    g = load_mesh(data, filename, normals="auto")
    if expect_file_normals:
        assert len(g.vertices) == 8
        np.testing.assert_allclose(np.abs(g.normals), 1 / np.sqrt(3), atol=1e-5)
    else:
        assert_flat(g)
    assert_flat(load_mesh(data, filename, normals="smooth"))


def test_bad_file_normals_are_replaced():
    data = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvn nan nan nan\nvn 0 0 0\nvn 0 0 5\nf 1//1 2//2 3//3\n"
    g = load_mesh(data, "bad-vn.obj")
    assert_valid(g)
    np.testing.assert_allclose(g.normals, np.tile([0, 0, 1.0], (3, 1)), atol=1e-6)


def test_degenerate_faces_are_dropped_quietly():
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [0, 0, 0]]
    f = [[0, 1, 2], [0, 1, 3], [0, 4, 1], [1, 1, 2]]  # collinear, coincident, repeated index
    for mode in ("auto", "smooth", "flat"):
        g = geometry_from_arrays(v, f, normals=mode)
        assert g.triangles == 1
        assert_valid(g)


def test_duplicate_vertices_are_not_errors_and_are_welded_for_smoothing():
    v = np.concatenate([SPHERE.vertices[SPHERE.faces].reshape(-1, 3)])  # triangle soup
    f = np.arange(len(v)).reshape(-1, 3)
    g = geometry_from_arrays(v, f, normals="smooth")
    assert len(g.vertices) == len(SPHERE.vertices)


def test_invalid_modes():
    data = EXPORTS["box"]["obj"][1]
    with pytest.raises(MeshError, match="invalid normals mode"):
        load_mesh(data, "b.obj", normals="phong")
    with pytest.raises(MeshError, match="invalid crease angle"):
        load_mesh(data, "b.obj", crease_angle_deg=-1)
    with pytest.raises(MeshError, match="invalid crease angle"):
        load_mesh(data, "b.obj", crease_angle_deg=float("nan"))
    with pytest.raises(MeshError, match="unsupported format"):
        load_mesh(data, "b.obj", fmt="fbx")


# --------------------------------------------------------------------------------------------------
# ids, limits, the Geometry object
# --------------------------------------------------------------------------------------------------


def test_content_id():
    data = EXPORTS["box"]["obj"][1]
    a = load_mesh(data, "a.obj")
    assert a.mesh_id == load_mesh(data, "other-name.obj").mesh_id
    assert len(a.mesh_id) == 64 and int(a.mesh_id, 16) >= 0
    assert a.mesh_id != load_mesh(data + b"\n", "a.obj").mesh_id
    assert a.mesh_id != load_mesh(data, "a.obj", normals="flat").mesh_id
    assert a.mesh_id != load_mesh(data, "a.obj", crease_angle_deg=45).mesh_id
    assert a.mesh_id == load_mesh(data, "a.obj", crease_angle_deg=30).mesh_id  # 30 == 30.0
    assert a.mesh_id != load_mesh(EXPORTS["box"]["off"][1], "a.off").mesh_id
    arr = geometry_from_arrays(BOX.vertices, BOX.faces)
    assert arr.mesh_id == geometry_from_arrays(BOX.vertices, BOX.faces).mesh_id
    assert arr.mesh_id != geometry_from_arrays(BOX.vertices * 2, BOX.faces).mesh_id
    assert geometry_from_arrays(BOX.vertices, BOX.faces, mesh_id="sample:box").mesh_id == "sample:box"


@pytest.mark.parametrize("case", CASES)
def test_content_id_without_parsing_matches_load(case):
    filename, data = EXPORTS["box"][case]
    for normals, crease in (("auto", 30.0), ("flat", 30), ("smooth", 45.0)):
        expected = load_mesh(data, filename, normals=normals, crease_angle_deg=crease).mesh_id
        assert content_id(data, filename, normals, crease) == expected


def test_max_triangles():
    filename, data = EXPORTS["sphere"]["obj"]
    assert load_mesh(data, filename, max_triangles=1280).triangles == 1280
    with pytest.raises(MeshError) as err:
        load_mesh(data, filename, max_triangles=1000)
    assert "1280" in str(err.value) and "1000" in str(err.value) and "exceeds the limit" in str(err.value)
    # binary STL is refused from its header alone
    filename, data = EXPORTS["sphere"]["stl_binary"]
    with pytest.raises(MeshError, match=r"declares 1280 faces, which exceeds the limit of 10 triangles"):
        load_mesh(data, filename, max_triangles=10)


def test_geometry_object():
    g = load_mesh(EXPORTS["box"]["obj"][1], "b.obj")
    assert g.triangles == 12
    assert g.diagonal == pytest.approx(np.sqrt(2**2 + 1 + 0.25))
    assert g.nbytes == g.vertices.nbytes + g.normals.nbytes + g.faces.nbytes + g.bounds.nbytes
    with pytest.raises(ValueError):
        g.vertices[0, 0] = 1.0  # shared by caches: read-only
    assert "triangles=12" in repr(g)


# --------------------------------------------------------------------------------------------------
# detection
# --------------------------------------------------------------------------------------------------


def test_detect_format_content_beats_extension():
    ply = EXPORTS["box"]["ply_ascii"][1]
    assert detect_format(ply, "model.obj") == "ply"
    assert detect_format(EXPORTS["box"]["stl_binary"][1], "x.glb") == "stl"
    assert detect_format(EXPORTS["box"]["obj"][1], "MODEL.PLY") == "obj"
    assert detect_format(b"solid x\nendsolid x\n", "e.stl") == "stl"  # no facet: extension decides
    assert detect_format(noise(100), "r.glb") == "glb"  # nothing matches: extension decides
    with pytest.raises(MeshError, match="unrecognized mesh format"):
        detect_format(noise(100), None)
    with pytest.raises(MeshError, match="empty file"):
        detect_format(b"", "x.obj")


def test_explicit_format_overrides_detection():
    _, obj = EXPORTS["box"]["obj"]
    with pytest.raises(MeshError, match="ply"):
        load_mesh(obj, "b.obj", fmt="ply")
    assert load_mesh(obj, "b.ply", fmt=".OBJ").triangles == 12


# --------------------------------------------------------------------------------------------------
# real meshes
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(REAL_MESHES))
def test_real_meshes(name):
    found = [p for p in (os.path.join(d, f"{name}.obj") for d in MESH_DIRS) if os.path.exists(p)]
    if not found:
        pytest.skip(f"extra coverage: {name}.obj is absent (../shared/meshes is not beside this checkout)")
    path = found[0]
    with open(path, "rb") as fh:
        data = fh.read()
    for mode in ("auto", "flat"):
        g = load_mesh(data, os.path.basename(path), normals=mode)
        assert_valid(g)
        assert g.triangles == REAL_MESHES[name]
        assert g.diagonal > 0


# --------------------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("case,data,filename,expected", BAD_MESHES, ids=[c[0] for c in BAD_MESHES])
def test_bad_meshes(case, data, filename, expected):
    assert expected == expected.lower()
    with pytest.raises(MeshError) as err:
        load_mesh(data, filename)
    assert expected in str(err.value).lower()


def test_bad_mesh_cases_are_unique():
    names = [c[0] for c in BAD_MESHES] + [c[0] for c in GOOD_MESHES]
    assert len(names) == len(set(names))


@pytest.mark.parametrize("case,data,filename,fmt,triangles", GOOD_MESHES, ids=[c[0] for c in GOOD_MESHES])
def test_good_tricky_meshes(case, data, filename, fmt, triangles):
    assert detect_format(data, filename) == fmt
    g = load_mesh(data, filename)
    assert_valid(g)
    assert g.triangles == triangles


def test_obj_relative_indices_follow_the_vertices_read_so_far():
    data = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 5 0 0\nv 6 0 0\nv 5 1 0\nf -3 -2 -1\n"
    g = load_mesh(data, "rel.obj")
    np.testing.assert_allclose(g.bounds, [[0, 0, 0], [6, 1, 0]])
    tri_x = np.sort(g.vertices[g.faces.astype(np.int64)][:, :, 0].max(axis=1))
    np.testing.assert_allclose(tri_x, [1, 6])


def test_arrays_validation():
    v = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    with pytest.raises(MeshError, match="out of range"):
        geometry_from_arrays(v, [[0, 1, 3]])
    with pytest.raises(MeshError, match="negative face index"):
        geometry_from_arrays(v, [[0, 1, -1]])
    with pytest.raises(MeshError, match="non-finite coordinate"):
        geometry_from_arrays([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    with pytest.raises(MeshError, match="shape"):
        geometry_from_arrays([[0, 0], [1, 0], [0, 1]], [[0, 1, 2]])
    with pytest.raises(MeshError, match="integers"):
        geometry_from_arrays(v, [[0, 1, 1.5]])
    with pytest.raises(MeshError, match="no triangles"):
        geometry_from_arrays(v, np.zeros((0, 3), int))
    with pytest.raises(MeshError, match="vertex_normals shape"):
        geometry_from_arrays(v, [[0, 1, 2]], vertex_normals=[[0, 0, 1]])
    g = geometry_from_arrays(v, [[0, 1, 2]], vertex_normals=[[0, 0, 2]] * 3)
    np.testing.assert_allclose(g.normals, [[0, 0, 1]] * 3)
    # a non-finite vertex nobody references is harmless and does not reach the output
    for mode in ("auto", "smooth", "flat"):
        g = geometry_from_arrays([*v, [np.inf, 0, 0]], [[0, 1, 2]], normals=mode)
        assert_valid(g)
        assert len(g.vertices) == 3


def _mutations(data: bytes, count: int, seed: str):
    for i in range(count):
        r = noise(8, f"{seed}{i}")
        pos = int.from_bytes(r[1:5], "little") % len(data)
        kind = r[0] % 4
        if kind == 0:
            yield data[:pos]
        elif kind == 1:
            yield data[:pos] + bytes([r[5]]) + data[pos + 1 :]
        elif kind == 2:
            yield data[:pos] + noise(r[5] % 32 + 1, f"m{seed}{i}") + data[pos + r[6] % 32 :]
        else:
            yield data[:pos] + b"0123456789-.e "[r[5] % 14 : r[5] % 14 + 1] + data[pos + 1 :]


@pytest.mark.parametrize("case", CASES)
def test_mutated_files_never_leak_library_errors(case):
    filename, data = EXPORTS["box"][case]
    for i, bad in enumerate(_mutations(data, 60, case)):
        try:
            g = load_mesh(bad, filename, normals=("auto", "smooth", "flat")[i % 3])
        except MeshError:
            continue
        assert_valid(g)  # garbage that parses is fine, but it must be a sound Geometry


def test_no_file_system_access(monkeypatch):
    obj = b"mtllib /etc/passwd\nusemtl x\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
    ply = (
        b"ply\nformat ascii 1.0\ncomment TextureFile /etc/passwd\nelement vertex 3\nproperty float x\n"
        b"property float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\n"
        b"end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
    )
    gltf = next(c for c in GOOD_MESHES if c[0] == "gltf_external_image_ignored")[1]
    files = [(obj, "m.obj"), (ply, "m.ply"), (gltf, "m.gltf")] + [EXPORTS["box"][c][::-1] for c in CASES]
    for data, name in files:
        load_mesh(data, name)  # warm up lazy imports first

    def refuse(*args, **kwargs):
        raise AssertionError(f"file system access: {args!r}")

    monkeypatch.setattr(builtins, "open", refuse)
    monkeypatch.setattr(io, "open", refuse)
    monkeypatch.setattr(os, "open", refuse)
    for data, name in files:
        assert load_mesh(data, name).triangles >= 1


def test_glb_lengths_checked_before_reading():
    _, glb = EXPORTS["box"]["glb"]
    length = struct.unpack("<I", glb[8:12])[0]
    assert length == len(glb)
    with pytest.raises(MeshError, match="header claims"):
        load_mesh(glb[:-4], "b.glb")
    # trailing bytes beyond the declared length are ignored
    assert load_mesh(glb + b"\0" * 8, "b.glb").triangles == 12
    tree = json.loads(glb[20 : 20 + struct.unpack("<I", glb[12:16])[0]])
    assert "buffers" in tree


def test_all_zero_file_normals_are_computed_as_if_absent() -> None:
    """A broken exporter's all-zero normals: the crease-angle normals of a mesh without any (a box keeps flat
    faces), not area-weighted ones 45 degrees off them."""
    box = trimesh.creation.box()
    plain = geometry_from_arrays(box.vertices, box.faces)
    zeros = geometry_from_arrays(box.vertices, box.faces, vertex_normals=np.zeros_like(box.vertices))
    np.testing.assert_allclose(zeros.normals[zeros.faces], plain.normals[plain.faces])
    assert np.allclose(np.abs(zeros.normals).max(axis=1), 1.0)  # each corner takes its face's normal
