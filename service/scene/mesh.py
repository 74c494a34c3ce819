"""Mesh intake: ``bytes + format -> Geometry``.

Only what ambient occlusion needs survives: world-space positions, per-vertex unit normals and
triangles. Materials, textures, UVs and colours are never loaded (so no image is ever decoded and no
texture file is ever looked up).

Loading goes through trimesh's own loaders, fed an in-memory stream, with a resolver that refuses
every external reference; each format gets cheap structural checks first (sizes claimed by headers,
declared element counts, URIs in glTF JSON, OBJ face indices) because trimesh silently drops, wraps
or truncates on several kinds of bad input. Every problem is reported as :class:`MeshError` whose
message names the format and what is wrong; no library exception escapes :func:`load_mesh`.

Normals (``normals=``):

* ``auto``   - the file's own vertex normals when it has them (OBJ ``vn``, PLY ``nx/ny/nz``, glTF
  ``NORMAL``), otherwise the same as ``smooth``.
* ``smooth`` - crease-angle normals: vertices are welded by position, then split again at every edge
  whose dihedral angle exceeds ``crease_angle_deg``; each corner fan gets the angle-weighted mean of
  its faces' normals. A box keeps flat faces, a scanned statue stays smooth.
* ``flat``   - per-face normals, vertices unshared.
"""

from __future__ import annotations

import hashlib
import io

import numpy as np
import trimesh
from trimesh.resolvers import Resolver

from service.scene import solid
from service.scene.geometry import FORMATS, NORMAL_MODES, Geometry, MeshError
from service.scene.mesh_formats import (
    PRECHECKS,
    Prechecked,
    as_bytes,
    check_format,
    detect_format,
    obj_scan,
    short_error,
)
from service.scene.normals import crease_normals_welded, flat_normals, own_normals

__all__ = [
    "FORMATS",
    "NORMAL_MODES",
    "Geometry",
    "MeshError",
    "content_id",
    "detect_format",
    "geometry_from_arrays",
    "load_mesh",
]


# --------------------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------------------


def load_mesh(
    data: bytes,
    filename: str | None = None,
    fmt: str | None = None,
    normals: str = "auto",
    crease_angle_deg: float = 30.0,
    max_triangles: int | None = None,
) -> Geometry:
    """Parse an uploaded mesh into a :class:`Geometry`; raises :class:`MeshError` for any bad input."""
    mode = _check_mode(normals)
    crease = _check_crease(crease_angle_deg)
    data = as_bytes(data)
    if not data:
        raise MeshError("empty file (0 bytes)")
    fmt = check_format(fmt) if fmt is not None else detect_format(data, filename)

    mesh_id = _content_id(data, fmt, mode, crease)

    pre = PRECHECKS[fmt](data)
    if max_triangles is not None and pre.min_triangles > max_triangles:
        raise MeshError(
            f"{fmt}: the file declares {pre.min_triangles} faces, which exceeds the limit of {max_triangles} triangles"
        )

    scene = _trimesh_load(pre, fmt)
    with np.errstate(all="ignore"):
        parts = _scene_parts(scene, fmt, keep_file_normals=(mode == "auto"))
    total = sum(len(p[1]) for p in parts)
    if total == 0:
        raise MeshError(f"{fmt}: no triangles: the file contains no triangle faces")
    if max_triangles is not None and total > max_triangles:
        raise MeshError(f"{fmt}: mesh has {total} triangles, which exceeds the limit of {max_triangles} triangles")
    if pre.check_truncation and total < pre.min_triangles:
        # the header promised more faces than the loader delivered: rows were lost
        raise MeshError(
            f"{fmt}: truncated or corrupt file: the header declares {pre.min_triangles} faces "
            f"but only {total} triangles could be read"
        )
    if fmt == "obj" and mode == "auto" and pre.obj_has_vn and all(p[2] is None for p in parts):
        # trimesh drops `vn` silently when a normal index is out of range: find out why they vanished
        obj_scan(pre.data)

    return _build(parts, mode, crease, mesh_id, fmt)


def _content_id(data: bytes, fmt: str, mode: str, crease: float) -> str:
    return hashlib.sha256(f"{fmt}\0{mode}\0{crease!r}\0".encode() + data).hexdigest()


def content_id(data: bytes, filename: str | None = None, normals: str = "auto", crease_angle_deg: float = 30.0) -> str:
    """The id :func:`load_mesh` would give these bytes, without parsing them (a cache key)."""
    data = as_bytes(data)
    if not data:
        raise MeshError("empty file (0 bytes)")
    return _content_id(data, detect_format(data, filename), _check_mode(normals), _check_crease(crease_angle_deg))


def geometry_from_arrays(
    vertices,
    faces,
    normals: str = "auto",
    crease_angle_deg: float = 30.0,
    vertex_normals=None,
    mesh_id: str | None = None,
) -> Geometry:
    """Build a :class:`Geometry` from arrays (procedural scenes, tests) with the same normal logic
    and validation as :func:`load_mesh`. ``vertex_normals`` play the file's normals in ``auto``."""
    mode = _check_mode(normals)
    crease = _check_crease(crease_angle_deg)
    label = "mesh arrays"
    try:
        v = np.array(vertices, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MeshError(f"{label}: vertices are not numeric ({exc})") from None
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshError(f"{label}: vertices must have shape (V, 3), got {v.shape}")
    f = _index_array(faces, label)
    n = None
    if vertex_normals is not None:
        try:
            n = np.array(vertex_normals, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise MeshError(f"{label}: vertex_normals are not numeric ({exc})") from None
        if n.shape != v.shape:
            raise MeshError(f"{label}: vertex_normals shape {n.shape} does not match vertices {v.shape}")
    if mesh_id is None:
        h = hashlib.sha256(f"arrays\0{mode}\0{crease!r}\0".encode())
        for a in (v, f, n):
            h.update(b"\0" if a is None else np.ascontiguousarray(a).tobytes())
        mesh_id = h.hexdigest()
    if len(f) == 0:
        raise MeshError(f"{label}: no triangles: the face array is empty")
    _check_indices(f, len(v), label)
    _check_finite(v, f, label)
    return _build([(v, f, n if mode == "auto" else None)], mode, crease, mesh_id, label)


# --------------------------------------------------------------------------------------------------
# argument checks
# --------------------------------------------------------------------------------------------------


def _check_mode(normals) -> str:
    if not isinstance(normals, str) or normals.lower() not in NORMAL_MODES:
        raise MeshError(f"invalid normals mode {normals!r}: expected one of {', '.join(NORMAL_MODES)}")
    return normals.lower()


def _check_crease(angle) -> float:
    try:
        a = float(angle)
    except (TypeError, ValueError):
        raise MeshError(f"invalid crease angle {angle!r}: expected degrees between 0 and 180") from None
    if not (0.0 <= a <= 180.0):
        raise MeshError(f"invalid crease angle {angle!r}: expected degrees between 0 and 180")
    return a


def _index_array(faces, label: str) -> np.ndarray:
    try:
        f = np.asarray(faces)
    except Exception as exc:
        raise MeshError(f"{label}: faces are not an index array ({exc})") from None
    if f.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3:
        raise MeshError(f"{label}: faces must have shape (F, 3), got {f.shape}")
    if f.dtype.kind in "iu":
        return f.astype(np.int64)
    if f.dtype.kind == "f" and np.all(np.isfinite(f)) and np.all(f == np.round(f)):
        return f.astype(np.int64)
    raise MeshError(f"{label}: face indices must be integers, got dtype {f.dtype}")


# --------------------------------------------------------------------------------------------------
# trimesh
# --------------------------------------------------------------------------------------------------


class _NoExternalResolver(Resolver):
    """Answers every lookup of an external asset (texture, .mtl, buffer file) with MeshError."""

    def __init__(self, fmt: str):
        self.fmt = fmt

    def get(self, key):
        raise MeshError(f"{self.fmt}: external reference {str(key)[:100]!r} is not allowed")

    def write(self, name, data):
        raise MeshError(f"{self.fmt}: writing {name!r} is not allowed")

    def namespaced(self, namespace):
        return self

    def keys(self):
        return []


def _trimesh_load(pre: Prechecked, fmt: str):
    try:
        load = getattr(trimesh, "load_scene", None)
        kwargs = {
            "file_type": fmt,
            "resolver": _NoExternalResolver(fmt),
            "process": False,  # no merging/cleaning: it would weld split normals and hide NaNs
            "skip_materials": True,  # never decode textures or look up .mtl / image files
        }
        stream = io.BytesIO(pre.data)
        with np.errstate(all="ignore"):  # NaN input makes trimesh's cross products warn
            if load is not None:
                return load(stream, **kwargs)
            return trimesh.load(stream, force="scene", **kwargs)  # trimesh < 4.5
    except MeshError:
        raise
    except Exception as exc:
        if fmt == "obj":
            obj_scan(pre.data)  # raises a precise message when a face reference is the culprit
        raise MeshError(f"{fmt}: corrupt or truncated file ({type(exc).__name__}: {short_error(exc)})") from None


def _file_normals(g) -> np.ndarray | None:
    """The vertex normals the file itself carried, or None. trimesh stores loaded normals in the
    mesh cache at construction; computed ones only appear there after `vertex_normals` is read."""
    try:
        cache = g._cache
        if "vertex_normals" not in cache:
            return None
        n = np.asarray(cache["vertex_normals"], dtype=np.float64)
    except Exception:
        return None
    if n.shape != g.vertices.shape:
        return None
    ok = np.isfinite(n).all(axis=1) & ((n * n).sum(axis=1) > 1e-24)
    return n if ok.any() else None


def _scene_parts(scene, fmt: str, keep_file_normals: bool) -> list:
    """World-space (vertices float64, faces int64, file normals or None) per triangle geometry."""
    if isinstance(scene, trimesh.Trimesh):
        items = [(np.eye(4), scene)]
    elif isinstance(scene, trimesh.Scene):
        items = []
        try:
            for node in scene.graph.nodes_geometry:
                matrix, name = scene.graph[node]
                items.append((np.asarray(matrix, dtype=np.float64), scene.geometry.get(name)))
        except Exception as exc:
            raise MeshError(f"{fmt}: corrupt scene graph ({type(exc).__name__}: {short_error(exc)})") from None
    else:
        items = []
    parts = []
    for matrix, g in items:
        if not isinstance(g, trimesh.Trimesh):
            continue  # points, paths: not surfaces
        faces = np.asarray(g.faces)
        if faces.size == 0:
            continue
        v = np.asarray(g.vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 3:
            raise MeshError(f"{fmt}: vertices must have 3 coordinates, got an array of shape {v.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise MeshError(f"{fmt}: faces must be triangles, got an array of shape {faces.shape}")
        faces = faces.astype(np.int64, copy=False)
        _check_indices(faces, len(v), fmt)
        n = _file_normals(g) if keep_file_normals else None
        if not np.array_equal(matrix, np.eye(4)):
            if matrix.shape != (4, 4) or not np.isfinite(matrix).all():
                raise MeshError(f"{fmt}: a node transform is not a finite 4x4 matrix")
            lin = matrix[:3, :3]
            v = v @ lin.T + matrix[:3, 3]
            if n is not None:
                try:
                    n = n @ np.linalg.inv(lin)  # inverse transpose, row-vector form
                except np.linalg.LinAlgError:
                    n = None
            if np.linalg.det(lin) < 0:
                faces = faces[:, ::-1]  # a mirror flips winding; keep front faces front
        _check_finite(v, faces, fmt)
        parts.append((v, faces, n))
    return parts


# --------------------------------------------------------------------------------------------------
# validation shared by files and arrays
# --------------------------------------------------------------------------------------------------


def _check_indices(faces: np.ndarray, nv: int, label: str) -> None:
    if faces.size == 0:
        return
    lo, hi = int(faces.min()), int(faces.max())
    if lo < 0:
        i = int(np.argmax((faces < 0).any(axis=1)))
        raise MeshError(f"{label}: negative face index {lo} (face {i} is {faces[i].tolist()})")
    if hi >= nv:
        i = int(np.argmax((faces >= nv).any(axis=1)))
        raise MeshError(
            f"{label}: face index {hi} out of range: the mesh has {nv} vertices (face {i} is {faces[i].tolist()})"
        )


def _check_finite(v: np.ndarray, faces: np.ndarray, label: str) -> None:
    finite = np.isfinite(v).all(axis=1)
    if finite.all():
        return
    bad = np.zeros(len(v), dtype=bool)
    bad[faces.ravel()] = True
    bad &= ~finite
    if bad.any():
        i = int(np.argmax(bad))
        raise MeshError(f"{label}: vertex {i} has a non-finite coordinate (NaN or infinity): {v[i].tolist()}")


# --------------------------------------------------------------------------------------------------
# normals and assembly
# --------------------------------------------------------------------------------------------------


def _any_usable_normal(n: np.ndarray) -> bool:
    length = np.sqrt((n * n).sum(axis=1))
    return bool((np.isfinite(length) & (length > 1e-12)).any())


def _build(parts: list, mode: str, crease: float, mesh_id: str, label: str) -> Geometry:
    with np.errstate(all="ignore"):
        return _build_inner(parts, mode, crease, mesh_id, label)


def _build_inner(parts: list, mode: str, crease: float, mesh_id: str, label: str) -> Geometry:
    total = sum(len(f) for _, f, _ in parts)
    own, computed = [], []
    for v, f, n in parts:
        v32 = v.astype(np.float32)
        if not np.isfinite(v32).all() and not np.isfinite(v32[f.ravel()]).all():
            raise MeshError(f"{label}: vertex coordinates exceed the float32 range (|x| > 3.4e38)")
        v = v32.astype(np.float64)
        if n is not None and not _any_usable_normal(n):
            # A broken exporter's all-zero normals carry nothing: computed as for a file without normals
            # (crease angle), not patched with area-weighted ones, which sit 45 degrees off a box's faces
            # (docs/stability.md, zero-normals: hemisphere RMSE 0.101 patched).
            n = None
        (own if n is not None else computed).append((v, f, n))

    blocks = []  # (vertices float64, normals float64 unit, faces int64)
    welded = None
    for v, f, n in own:
        blocks.append(own_normals(v, f, n))
    if computed:
        if len(computed) == 1:
            v, f, _ = computed[0]
        else:
            offsets = np.cumsum([0] + [len(p[0]) for p in computed[:-1]])
            v = np.concatenate([p[0] for p in computed])
            f = np.concatenate([p[1] + o for p, o in zip(computed, offsets, strict=True)])
        if mode == "flat":
            blocks.append(flat_normals(v, f))
        else:
            *block, welded = crease_normals_welded(v, f, crease)
            blocks.append(tuple(block))

    blocks = [b for b in blocks if len(b[2])]
    if not blocks:
        raise MeshError(f"{label}: no triangles: all {total} triangles are degenerate (zero area)")
    offsets = np.cumsum([0] + [len(b[0]) for b in blocks[:-1]])
    vertices = np.concatenate([b[0] for b in blocks]).astype(np.float32)
    normals = np.concatenate([b[1] for b in blocks]).astype(np.float32)
    faces = np.concatenate([b[2] + o for b, o in zip(blocks, offsets, strict=True)])
    if len(vertices) >= 2**32:
        raise MeshError(f"{label}: too many vertices ({len(vertices)}) for 32-bit indices")
    faces = faces.astype(np.uint32)
    bounds = np.stack([vertices.min(axis=0), vertices.max(axis=0)]).astype(np.float64)
    for a in (vertices, normals, faces, bounds):
        a.setflags(write=False)
    # Found here, where meshes load (off the server's event loop), not on first use (the bunny: 26 ms).
    # The crease normals' weld is the whole mesh's when they made every block.
    closed = solid.find(vertices, faces, welded if len(blocks) == 1 and not own else None)
    return Geometry(vertices=vertices, normals=normals, faces=faces, bounds=bounds, mesh_id=mesh_id, solid_hint=closed)
