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
import importlib.util
import io
import json
import re
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from trimesh.resolvers import Resolver

FORMATS = ("obj", "ply", "stl", "off", "glb", "gltf")
NORMAL_MODES = ("auto", "smooth", "flat")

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


class MeshError(ValueError):
    """The client's mesh is unusable; the message says exactly why (format, limit, location)."""


@dataclass(frozen=True, eq=False, repr=False)
class Geometry:
    """Render-ready triangle mesh. Arrays are read-only so one instance can be shared by caches."""

    vertices: np.ndarray  # (V,3) float32, world space
    normals: np.ndarray  # (V,3) float32, unit length
    faces: np.ndarray  # (F,3) uint32 into vertices
    bounds: np.ndarray  # (2,3) float64 min/max of the vertices
    mesh_id: str  # sha256 hex of (format, normals mode, crease angle, raw bytes)

    @property
    def triangles(self) -> int:
        return len(self.faces)

    @property
    def diagonal(self) -> float:
        return float(np.linalg.norm(self.bounds[1] - self.bounds[0]))

    @property
    def nbytes(self) -> int:
        return int(self.vertices.nbytes + self.normals.nbytes + self.faces.nbytes + self.bounds.nbytes)

    def __repr__(self) -> str:
        return (
            f"Geometry(mesh_id={self.mesh_id[:12]}..., vertices={len(self.vertices)}, "
            f"triangles={self.triangles}, diagonal={self.diagonal:.4g})"
        )


# --------------------------------------------------------------------------------------------------
# public API
# --------------------------------------------------------------------------------------------------


def detect_format(data: bytes, filename: str | None = None) -> str:
    """Name the format of ``data``: the content decides, the filename extension only breaks ties
    (several formats match, or none does - then the format's own checks explain what is wrong)."""
    data = _as_bytes(data)
    if not data:
        raise MeshError("empty file (0 bytes)")
    ext = _extension(filename)
    candidates = _sniff(data)
    if len(candidates) == 1:
        return candidates[0]
    if candidates:
        return ext if ext in candidates else candidates[0]
    if ext is not None:
        return ext
    named = f"and the filename {filename!r} has no known extension" if filename else "and no filename was given"
    raise MeshError(f"unrecognized mesh format: the content looks like none of {', '.join(FORMATS)} {named}")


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
    data = _as_bytes(data)
    if not data:
        raise MeshError("empty file (0 bytes)")
    fmt = _check_format(fmt) if fmt is not None else detect_format(data, filename)

    mesh_id = _content_id(data, fmt, mode, crease)

    pre = _PRECHECKS[fmt](data)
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
        _obj_scan(pre.data)

    return _build(parts, mode, crease, mesh_id, fmt)


def _content_id(data: bytes, fmt: str, mode: str, crease: float) -> str:
    return hashlib.sha256(f"{fmt}\0{mode}\0{crease!r}\0".encode() + data).hexdigest()


def content_id(data: bytes, filename: str | None = None, normals: str = "auto", crease_angle_deg: float = 30.0) -> str:
    """The id :func:`load_mesh` would give these bytes, without parsing them (a cache key)."""
    data = _as_bytes(data)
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


def _as_bytes(data) -> bytes:
    if isinstance(data, bytes):
        return data
    if isinstance(data, bytearray | memoryview):
        return bytes(data)
    raise MeshError(f"mesh data must be bytes, not {type(data).__name__}")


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


def _check_format(fmt) -> str:
    f = str(fmt).strip().lower().lstrip(".")
    if f not in FORMATS:
        raise MeshError(f"unsupported format {fmt!r}: expected one of {', '.join(FORMATS)}")
    return f


def _extension(filename: str | None) -> str | None:
    if not filename:
        return None
    name = str(filename).replace("\\", "/").rsplit("/", 1)[-1]
    if "." not in name:
        return None
    ext = name.rsplit(".", 1)[-1].strip().lower()
    return ext if ext in FORMATS else None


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
# sniffing
# --------------------------------------------------------------------------------------------------

_CONTROL = bytes([*range(0, 9), *range(14, 32), 127])  # not tab, LF, VT, FF, CR
_NOT_CONTROL = bytes(b for b in range(256) if b not in _CONTROL)
_CONTROL_RE = re.compile(rb"[\x00-\x08\x0e-\x1f\x7f]")
_PLY_MAGIC = re.compile(rb"ply[ \t]*\r?\n")
_OFF_MAGIC = re.compile(rb"(?:[ \t\r\n]*#[^\n]*\n)*[ \t\r\n]*(?:ST)?C?N?OFF(?=\s|$)")
_STL_SOLID = re.compile(rb"\s*solid", re.I)
_OBJ_LINE = re.compile(rb"(?m)^[ \t]*(?:v|f)[ \t]")
_SNIFF_BYTES = 65536


def _has_control(data: bytes) -> bool:
    return bool(data.translate(None, _NOT_CONTROL))


def _sniff(data: bytes) -> list[str]:
    head = data[:_SNIFF_BYTES]
    found = []
    if head[:4] == b"glTF":
        found.append("glb")
    if _PLY_MAGIC.match(head):
        found.append("ply")
    if _OFF_MAGIC.match(head):
        found.append("off")
    text_head = not _has_control(head)
    if text_head and head.lstrip(b"\xef\xbb\xbf \t\r\n")[:1] == b"{":
        found.append("gltf")
    binary_stl = len(data) >= 84 and 84 + 50 * int.from_bytes(data[80:84], "little") == len(data)
    if binary_stl or (text_head and _STL_SOLID.match(head) and b"facet" in head.lower()):
        found.append("stl")
    if text_head and _OBJ_LINE.search(head):
        found.append("obj")
    return found


# --------------------------------------------------------------------------------------------------
# per-format structural checks, run before trimesh sees the bytes
# --------------------------------------------------------------------------------------------------


@dataclass
class _Pre:
    data: bytes  # what the trimesh loader gets (may be trimmed/rewritten)
    min_triangles: int = 0  # lower bound from headers: for the early limit and the truncation check
    check_truncation: bool = False  # min_triangles comes from a declared count trimesh may not honour
    obj_has_vn: bool = False


def _reject_binary(fmt: str, data: bytes, offset: int = 0) -> None:
    if _has_control(data):
        m = _CONTROL_RE.search(data)
        pos = m.start() if m else 0
        raise MeshError(
            f"{fmt}: unexpected binary data (byte 0x{data[pos]:02x} at offset {pos + offset}): "
            f"the file is corrupt or not a text {fmt.upper()} file"
        )


def _strip_padding(data: bytes) -> bytes:
    # old tools pad text files with NULs or end them with Ctrl-Z
    return data.rstrip(b"\x00\x1a")


# ---- OBJ ---------------------------------------------------------------------------------------

# a face line holding a negative index or an index 0: trimesh wraps negatives around the *whole*
# vertex list (OBJ means "relative to the vertices read so far") and silently maps 0 to vertex 1
_OBJ_SUSPICIOUS = re.compile(rb"\n[ \t]*f[ \t][^\n]*?(?<=[ \t/])(?:-|0+(?![0-9.]))")


def _precheck_obj(data: bytes) -> _Pre:
    text = _strip_padding(data)
    _reject_binary("obj", text)
    if not _OBJ_LINE.search(text):
        raise MeshError("obj: no triangles: the file has no 'v' or 'f' lines (not a Wavefront OBJ file?)")
    if _has_inline_comment(text):
        text = re.sub(rb"#[^\n]*", b"", text)  # trimesh fails on `f 1 2 3  # note`
    if _OBJ_SUSPICIOUS.search(text) or _OBJ_SUSPICIOUS.match(b"\n" + text[:4096]):
        rewritten = _obj_scan(text)
        if rewritten is not None:
            text = rewritten
    has_vn = text.startswith(b"vn") or b"\nvn " in text or b"\nvn\t" in text
    faces = text.count(b"\nf ") + text.startswith(b"f ")
    return _Pre(text, min_triangles=faces, obj_has_vn=has_vn)


def _has_inline_comment(text: bytes) -> bool:
    """Whether a '#' follows data on some line (whole-line comments are fine for trimesh)."""
    pos, seen = text.find(b"#"), 0
    while pos >= 0:
        start = text.rfind(b"\n", 0, pos) + 1
        if text[start:pos].strip():
            return True
        seen += 1
        if seen > 10000:
            return True  # comment-heavy file: stripping them all is cheaper than looking
        end = text.find(b"\n", pos)
        if end < 0:
            return False
        pos = text.find(b"#", end)
    return False


def _obj_scan(text: bytes) -> bytes | None:
    """Exact line-by-line check of OBJ face references. Raises MeshError naming the line; returns
    the text with relative (negative) indices made absolute when it had any, else None."""
    text = text.replace(b"\r\n", b"\n").replace(b"\\\n", b"")
    lines = text.split(b"\n")
    total_v = total_n = 0
    for ln in lines:
        s = ln.lstrip()
        if s[:2] in (b"v ", b"v\t"):
            total_v += 1
        elif s[:3] in (b"vn ", b"vn\t"):
            total_n += 1

    plural = {"vertex": "vertices", "normal": "normals"}

    def resolve(tok: bytes, so_far: int, total: int, what: str, lineno: int) -> int:
        try:
            i = int(tok)
        except ValueError:
            shown = tok.decode(errors="replace")[:40]
            raise MeshError(f"obj: line {lineno}: malformed face entry {shown!r}") from None
        kind = "face" if what == "vertex" else what
        if i == 0:
            raise MeshError(f"obj: line {lineno}: {kind} index 0 is invalid (OBJ indices start at 1)")
        if i > 0:
            if i > total:
                raise MeshError(
                    f"obj: line {lineno}: {kind} index {i} out of range: the file has {total} {plural[what]}"
                )
            return i
        if -i > so_far:
            raise MeshError(
                f"obj: line {lineno}: relative {kind} index {i} out of range: only {so_far} {plural[what]} precede it"
            )
        return so_far + i + 1

    nv = nn = 0
    changed = False
    for k, ln in enumerate(lines):
        s = ln.lstrip()
        if s[:2] in (b"v ", b"v\t"):
            nv += 1
            continue
        if s[:3] in (b"vn ", b"vn\t"):
            nn += 1
            continue
        if s[:2] not in (b"f ", b"f\t"):
            continue
        out = [b"f"]
        line_changed = False
        for tok in s.split()[1:]:
            comps = tok.split(b"/")
            vi = resolve(comps[0], nv, total_v, "vertex", k + 1)
            if len(comps) >= 3 and comps[2]:
                ni = resolve(comps[2], nn, total_n, "normal", k + 1)
                if ni != int(comps[2]):
                    comps[2] = str(ni).encode()
                    line_changed = True
            if vi != int(comps[0]):
                comps[0] = str(vi).encode()
                line_changed = True
            out.append(b"/".join(comps))
        if line_changed:
            lines[k] = b" ".join(out)
            changed = True
    return b"\n".join(lines) if changed else None


# ---- PLY ---------------------------------------------------------------------------------------


def _precheck_ply(data: bytes) -> _Pre:
    if not _PLY_MAGIC.match(data):
        raise MeshError("ply: missing 'ply' magic line: not a PLY file")
    m = re.search(rb"end_header[ \t]*\r?\n", data[: 1 << 20])
    if m is None:
        raise MeshError("ply: truncated or corrupt header: no 'end_header' line")
    header = data[: m.start()]
    _reject_binary("ply", header)
    fmt_kind = None
    counts: dict[str, int] = {}
    for raw in header.decode("latin-1").splitlines()[1:]:
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) >= 2:
            fmt_kind = words[1]
        elif words[0] == "element" and len(words) >= 3:
            try:
                n = int(words[2])
            except ValueError:
                raise MeshError(f"ply: malformed header line {raw.strip()!r}") from None
            if n < 0:
                raise MeshError(f"ply: malformed header line {raw.strip()!r}")
            counts[words[1]] = n
    if fmt_kind not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise MeshError(f"ply: unsupported or missing format line ({fmt_kind!r})")
    faces = counts.get("face", 0)
    if fmt_kind == "ascii":
        body = _strip_padding(data[m.end() :])
        _reject_binary("ply", body, offset=m.end())
        rows = sum(counts.values())
        lines = body.count(b"\n") + (0 if body.endswith(b"\n") or not body else 1)
        if lines < rows:
            raise MeshError(
                f"ply: truncated file: the header declares {rows} data rows "
                f"({counts.get('vertex', 0)} vertices, {faces} faces) but only {lines} lines follow"
            )
    return _Pre(data, min_triangles=faces, check_truncation=True)


# ---- OFF ---------------------------------------------------------------------------------------


def _precheck_off(data: bytes) -> _Pre:
    text = _strip_padding(data)
    _reject_binary("off", text)
    m = _OFF_MAGIC.match(text)
    if m is None:
        raise MeshError("off: missing 'OFF' header keyword: not an OFF file")
    rest = text[m.end() :]
    lines = (ln.split(b"#", 1)[0].strip() for ln in rest.split(b"\n"))
    counts_line = next((ln for ln in lines if ln), None)
    try:
        nv, nf = (int(x) for x in counts_line.split()[:2])
    except (AttributeError, ValueError):
        raise MeshError("off: missing or malformed vertex/face count line after 'OFF'") from None
    if nv < 0 or nf < 0:
        raise MeshError(f"off: negative vertex/face counts ({nv}, {nf})")
    if rest.count(b"\n") < nv + nf:  # cheap test first, exact count only when it may be short
        data_lines = sum(1 for ln in lines if ln)
        if data_lines < nv + nf:
            raise MeshError(
                f"off: truncated file: the header declares {nv} vertices and {nf} faces "
                f"but only {data_lines} data lines follow"
            )
    return _Pre(text, min_triangles=nf, check_truncation=True)


# ---- STL ---------------------------------------------------------------------------------------


def _precheck_stl(data: bytes) -> _Pre:
    n = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    if n >= 0 and 84 + 50 * n == len(data):
        return _Pre(data, min_triangles=n)
    head = data[:_SNIFF_BYTES]
    if _STL_SOLID.match(head) and (b"facet" in head.lower() or not _has_control(head)):
        text = _strip_padding(data)
        _reject_binary("stl", text)
        lower = text.lower()
        if b"endsolid" not in lower:
            raise MeshError("stl: truncated ASCII STL: no closing 'endsolid' line")
        return _Pre(text, min_triangles=lower.count(b"endfacet"), check_truncation=True)
    if n < 0:
        raise MeshError(
            f"stl: truncated binary STL: {len(data)} bytes is shorter than the 84-byte header (and it is not ASCII STL)"
        )
    raise MeshError(
        f"stl: binary STL size mismatch: the header says {n} triangles ({84 + 50 * n} bytes) but the "
        f"file has {len(data)} bytes (truncated or corrupt, and not ASCII STL)"
    )


# ---- glTF / GLB --------------------------------------------------------------------------------

_DATA_URI = re.compile(r"data:[^,]*;base64,", re.I)
_GLTF_COMPONENT_BYTES = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
_BUFFERLESS_MIN_BYTES = 16 << 20
# geometry compression trimesh cannot undo here: it would leave placeholder zeros, i.e. a mesh
# of degenerate triangles, instead of failing
_UNDECODABLE = {"EXT_meshopt_compression", "KHR_meshopt_compression"} | (
    set() if importlib.util.find_spec("DracoPy") else {"KHR_draco_mesh_compression"}
)
_GLTF_TYPE_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


def _precheck_glb(data: bytes) -> _Pre:
    if len(data) < 12:
        raise MeshError(f"glb: truncated file: {len(data)} bytes is shorter than the 12-byte GLB header")
    if data[:4] != b"glTF":
        raise MeshError("glb: not a GLB file (missing 'glTF' magic)")
    version = int.from_bytes(data[4:8], "little")
    if version != 2:
        raise MeshError(f"glb: unsupported GLB version {version} (only glTF 2.0 is supported)")
    length = int.from_bytes(data[8:12], "little")
    if length > len(data):
        raise MeshError(f"glb: header claims {length} bytes but only {len(data)} were sent (truncated file)")
    if length < 20:
        raise MeshError(f"glb: header length {length} is too small for a JSON chunk")
    chunks = []
    pos = 12
    while pos + 8 <= length:
        clen = int.from_bytes(data[pos : pos + 4], "little")
        ctype = data[pos + 4 : pos + 8]
        if pos + 8 + clen > length:
            name = ctype.decode("latin-1").strip("\0 ") or "?"
            raise MeshError(
                f"glb: chunk {len(chunks)} ({name}) claims {clen} bytes but only {length - pos - 8} "
                "remain (truncated or corrupt file)"
            )
        chunks.append((ctype, pos + 8, clen))
        pos += 8 + clen
    if not chunks or chunks[0][0] != b"JSON":
        raise MeshError("glb: the first chunk is not the JSON chunk (corrupt file)")
    _, start, clen = chunks[0]
    tree = _parse_gltf_json("glb", data[start : start + clen])
    bins = [c for c in chunks[1:] if c[0] == b"BIN\0"]
    bin_len = bins[0][2] if bins else None
    tris = _check_gltf_tree("glb", tree, bin_len, len(data))
    return _Pre(data[:length], min_triangles=tris)


def _precheck_gltf(data: bytes) -> _Pre:
    tree = _parse_gltf_json("gltf", data)
    tris = _check_gltf_tree("gltf", tree, None, len(data))
    return _Pre(data, min_triangles=tris)


def _parse_gltf_json(fmt: str, raw: bytes) -> dict:
    try:
        tree = json.loads(raw.decode("utf-8-sig"))
    except UnicodeDecodeError as exc:
        raise MeshError(f"{fmt}: invalid glTF JSON: not UTF-8 text (corrupt file): {exc}") from None
    except (ValueError, RecursionError) as exc:
        raise MeshError(f"{fmt}: invalid glTF JSON (truncated or corrupt file): {_short(exc)}") from None
    if not isinstance(tree, dict):
        raise MeshError(f"{fmt}: invalid glTF JSON: the top level is not an object")
    return tree


def _check_gltf_tree(fmt: str, tree: dict, bin_len: int | None, upload: int) -> int:
    """Refuse external URIs and sizes no upload can back; returns a lower bound on triangles."""
    try:
        return _check_gltf_tree_inner(fmt, tree, bin_len, upload)
    except MeshError:
        raise
    except Exception as exc:  # wrong JSON types etc.
        raise MeshError(f"{fmt}: malformed glTF structure ({type(exc).__name__}: {_short(exc)})") from None


def _check_gltf_tree_inner(fmt: str, tree: dict, bin_len: int | None, upload: int) -> int:
    version = str(tree.get("asset", {}).get("version", "2.0"))
    if not version.startswith("2"):
        raise MeshError(f"{fmt}: unsupported glTF version {version!r} (only 2.0 is supported)")
    sizes = []
    for i, buf in enumerate(tree.get("buffers", [])):
        uri = buf.get("uri")
        if uri is None:
            if fmt != "glb" or i != 0 or bin_len is None:
                raise MeshError(f"{fmt}: buffer {i} has no uri and no GLB binary chunk backs it")
            sizes.append(bin_len)
            continue
        if not isinstance(uri, str) or not _DATA_URI.match(uri):
            shown = uri[:100] if isinstance(uri, str) else uri
            raise MeshError(
                f"{fmt}: external URI {shown!r} is not allowed (buffer {i}): only embedded base64 "
                "'data:' URIs are accepted, nothing is fetched from files or the network"
            )
        payload = uri[uri.index(",") + 1 :].rstrip()
        sizes.append(len(payload) * 3 // 4 - (len(payload) - len(payload.rstrip("="))))
    for i, view in enumerate(tree.get("bufferViews", [])):
        b = view["buffer"]
        if not (0 <= b < len(sizes)):
            raise MeshError(f"{fmt}: bufferView {i} refers to missing buffer {b}")
        offset, length = int(view.get("byteOffset", 0)), int(view["byteLength"])
        if offset < 0 or length < 0:
            raise MeshError(f"{fmt}: bufferView {i} has a negative byteOffset or byteLength")
        end = offset + length
        if end > sizes[b]:
            raise MeshError(
                f"{fmt}: bufferView {i} ends at byte {end} but buffer {b} holds only {sizes[b]} bytes "
                "(truncated or corrupt file)"
            )
    accessors = tree.get("accessors", [])
    for i, acc in enumerate(accessors):
        if "bufferView" not in acc:
            # trimesh allocates zeros for these (sparse accessors, extension placeholders): never
            # let the JSON alone choose an allocation size
            item = _GLTF_TYPE_COMPONENTS.get(acc.get("type"), 16) * _GLTF_COMPONENT_BYTES.get(
                acc.get("componentType"), 8
            )
            size = int(acc["count"]) * item
            if size > max(4 * upload, _BUFFERLESS_MIN_BYTES):
                raise MeshError(
                    f"{fmt}: accessor {i} declares {acc['count']} elements ({size} bytes) without a "
                    f"bufferView, far more than the {upload}-byte file can describe"
                )
    used = set(tree.get("extensionsRequired") or ())
    for mesh in tree.get("meshes", []):
        for prim in mesh.get("primitives", []):
            used.update(prim.get("extensions") or ())
    if used & _UNDECODABLE:
        raise MeshError(
            f"{fmt}: geometry compressed with {', '.join(sorted(used & _UNDECODABLE))}, which this server cannot decode"
        )
    tris = 0
    for mesh in tree.get("meshes", []):
        for prim in mesh.get("primitives", []):
            mode = prim.get("mode", 4)
            idx = prim.get("indices", prim.get("attributes", {}).get("POSITION"))
            if not isinstance(idx, int) or not (0 <= idx < len(accessors)):
                continue
            count = int(accessors[idx].get("count", 0))
            tris += count // 3 if mode == 4 else max(count - 2, 0) if mode == 5 else 0
    return tris


_PRECHECKS = {
    "obj": _precheck_obj,
    "ply": _precheck_ply,
    "stl": _precheck_stl,
    "off": _precheck_off,
    "glb": _precheck_glb,
    "gltf": _precheck_gltf,
}


# --------------------------------------------------------------------------------------------------
# trimesh
# --------------------------------------------------------------------------------------------------


def _short(exc: BaseException, limit: int = 200) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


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


def _trimesh_load(pre: _Pre, fmt: str):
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
            _obj_scan(pre.data)  # raises a precise message when a face reference is the culprit
        raise MeshError(f"{fmt}: corrupt or truncated file ({type(exc).__name__}: {_short(exc)})") from None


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
            raise MeshError(f"{fmt}: corrupt scene graph ({type(exc).__name__}: {_short(exc)})") from None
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
        (own if n is not None else computed).append((v, f, n))

    blocks = []  # (vertices float64, normals float64 unit, faces int64)
    for v, f, n in own:
        blocks.append(_with_own_normals(v, f, n))
    if computed:
        if len(computed) == 1:
            v, f, _ = computed[0]
        else:
            offsets = np.cumsum([0] + [len(p[0]) for p in computed[:-1]])
            v = np.concatenate([p[0] for p in computed])
            f = np.concatenate([p[1] + o for p, o in zip(computed, offsets, strict=True)])
        blocks.append(_flat(v, f) if mode == "flat" else _crease(v, f, crease))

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
    return Geometry(vertices=vertices, normals=normals, faces=faces, bounds=bounds, mesh_id=mesh_id)


def _face_normals(v: np.ndarray, f: np.ndarray):
    """Unit face normals and doubled areas of the non-degenerate faces, plus the kept faces."""
    a = v[f[:, 0]]
    cross = np.cross(v[f[:, 1]] - a, v[f[:, 2]] - a)
    area2 = np.sqrt((cross * cross).sum(axis=1))
    keep = area2 > 0
    if not keep.all():
        f, cross, area2 = f[keep], cross[keep], area2[keep]
    return f, cross / area2[:, None], area2


def _flat(v: np.ndarray, f: np.ndarray):
    f, fn, _ = _face_normals(v, f)
    verts = v[f].reshape(-1, 3)
    return verts, np.repeat(fn, 3, axis=0), np.arange(len(verts), dtype=np.int64).reshape(-1, 3)


def _with_own_normals(v: np.ndarray, f: np.ndarray, n: np.ndarray):
    f, fn, area2 = _face_normals(v, f)
    used, inverse = np.unique(f.ravel(), return_inverse=True)
    f = inverse.reshape(-1, 3)
    v, n = v[used], n[used]
    length = np.sqrt((n * n).sum(axis=1))
    good = np.isfinite(length) & (length > 1e-12)
    n = np.where(good[:, None], n / np.where(good, length, 1.0)[:, None], 0.0)
    if not good.all():
        # patch unusable file normals with area-weighted face normals around the vertex
        patch = _accumulate(len(v), f.ravel(), np.repeat(fn * area2[:, None], 3, axis=0))
        n[~good] = _unit_or(patch[~good], fn[0])
    return v, n, f


def _accumulate(size: int, index: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.stack([np.bincount(index, weights=values[:, k], minlength=size) for k in range(3)], axis=1)


def _unit_or(vec: np.ndarray, fallback) -> np.ndarray:
    length = np.sqrt((vec * vec).sum(axis=1))
    ok = length > 1e-300
    out = np.empty_like(vec)
    out[ok] = vec[ok] / length[ok, None]
    out[~ok] = fallback
    return out


def _weld(v: np.ndarray, f: np.ndarray):
    """Merge vertices with bit-identical float32 positions (UV seams, STL triangle soup)."""
    key = np.ascontiguousarray(v.astype(np.float32) + np.float32(0.0))  # -0.0 -> 0.0
    bits = key.view(np.uint32).astype(np.uint64)
    # sorting one 64-bit hash is several times faster than sorting 12-byte rows; collisions are
    # detected below and fall back to the exact (slow) row sort
    h = (bits[:, 0] | (bits[:, 1] << np.uint64(32))) ^ (bits[:, 2] * np.uint64(0x9E3779B97F4A7C15))
    _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    if not np.array_equal(key[first][inverse], key):
        rows = key.view(np.dtype((np.void, key.dtype.itemsize * 3))).ravel()
        _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
    return v[first], inverse[f]


def _crease(v: np.ndarray, f: np.ndarray, crease_deg: float):
    """Crease-angle vertex normals: corners around a welded vertex share a normal when they are
    connected through edges whose dihedral angle is at most the crease angle."""
    pos, f = _weld(v, f)
    f, fn, area2 = _face_normals(pos, f)
    m = len(f)
    if m == 0:
        return pos[:0], pos[:0], f
    nc = 3 * m
    corner_v = f.ravel()
    # corner angles (weights): angle between the two edges leaving the corner
    p0, p1, p2 = pos[f[:, 0]], pos[f[:, 1]], pos[f[:, 2]]
    d01, d12, d20 = p1 - p0, p2 - p1, p0 - p2
    dots = -np.stack(
        [np.einsum("ij,ij->i", d01, d20), np.einsum("ij,ij->i", d12, d01), np.einsum("ij,ij->i", d20, d12)],
        axis=1,
    )
    weight = np.arctan2(area2[:, None], dots).ravel()  # |cross| = doubled area at every corner
    # edge e = corner e -> next corner of the same face
    corner_next = (3 * (np.arange(nc) // 3) + (np.arange(nc) + 1) % 3).astype(np.int64)
    a, b = corner_v, corner_v[corner_next]
    key = np.minimum(a, b) * np.int64(len(pos)) + np.maximum(a, b)
    order = np.argsort(key)
    ks = key[order]
    starts = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    counts = np.diff(np.r_[starts, nc])
    pairs = starts[counts == 2]  # manifold edges; boundary and non-manifold edges stay creases
    e1, e2 = order[pairs], order[pairs + 1]
    cos_limit = np.cos(np.radians(crease_deg)) - 1e-12
    smooth = np.einsum("ij,ij->i", fn[e1 // 3], fn[e2 // 3]) >= cos_limit
    e1, e2 = e1[smooth], e2[smooth]
    same_dir = a[e1] == a[e2]  # inconsistent winding between the two faces
    rows = np.r_[e1, corner_next[e1]]
    cols = np.r_[np.where(same_dir, e2, corner_next[e2]), np.where(same_dir, corner_next[e2], e2)]

    graph = coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(nc, nc)).tocsr()
    ncomp, labels = connected_components(graph, directed=False)
    face_of_corner = np.repeat(np.arange(m), 3)
    sums = _accumulate(ncomp, labels, fn[face_of_corner] * weight[:, None])
    first = np.empty(ncomp, dtype=np.int64)
    first[labels] = np.arange(nc)  # some corner of each component: all sit on the same vertex
    normals = _unit_or(sums, 0.0)
    zero = ~np.isfinite(normals).all(axis=1) | ((normals * normals).sum(axis=1) < 0.5)
    if zero.any():
        normals[zero] = fn[face_of_corner[first[zero]]]
    return pos[corner_v[first]], normals, labels.astype(np.int64).reshape(m, 3)
