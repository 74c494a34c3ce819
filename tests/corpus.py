"""Generated corpus of bad (and tricky-but-good) mesh uploads.

``BAD_MESHES``: ``(case, data, filename, expected)`` - loading must raise ``MeshError`` whose message,
lower-cased, contains ``expected``. The API tests reuse these for their 4xx answers, so the expected
fragments are part of the contract: keep them specific and stable.

``GOOD_MESHES``: ``(case, data, filename, fmt, triangles)`` - inputs that look suspicious but must
load, detected as ``fmt`` with ``triangles`` triangles.

Everything is built in memory from a trimesh box/icosphere and fixed "random" bytes (sha256 in counter
mode, so the bytes never change between runs, Python or numpy versions).
"""

from __future__ import annotations

import base64
import hashlib
import json
import struct

import trimesh

__all__ = ["BAD_MESHES", "GOOD_MESHES", "noise"]


def noise(n: int, seed: str = "corpus") -> bytes:
    """``n`` deterministic pseudo-random bytes."""
    out = bytearray()
    counter = 0
    while len(out) < n:
        out += hashlib.sha256(f"{seed}:{counter}".encode()).digest()
        counter += 1
    return bytes(out[:n])


def _as_bytes(x) -> bytes:
    return x.encode() if isinstance(x, str) else bytes(x)


def _cut_half(data: bytes) -> bytes:
    return data[: len(data) // 2]


def _splice(data: bytes, at: int, n: int = 48, seed: str = "splice") -> bytes:
    """Overwrite ``n`` bytes at ``at`` with noise (file length unchanged)."""
    return data[:at] + noise(n, seed) + data[at + n :]


def _corrupt_middle(data: bytes, seed: str) -> bytes:
    return _splice(data, len(data) // 2 - 24, 48, seed)


_BOX = trimesh.creation.box()
_OBJ = _as_bytes(trimesh.exchange.obj.export_obj(_BOX, include_normals=False))
_PLY_ASCII = _as_bytes(trimesh.exchange.ply.export_ply(_BOX, encoding="ascii", vertex_normal=False))
_PLY_BIN = _as_bytes(trimesh.exchange.ply.export_ply(_BOX, encoding="binary", vertex_normal=False))
_STL_ASCII = _as_bytes(trimesh.exchange.stl.export_stl_ascii(_BOX))
_STL_BIN = _as_bytes(trimesh.exchange.stl.export_stl(_BOX))
_OFF = _as_bytes(trimesh.exchange.off.export_off(_BOX))
_GLB = _as_bytes(trimesh.Scene(_BOX).export(file_type="glb"))
_GLTF = _as_bytes(trimesh.Scene(_BOX).export(file_type="gltf", embed_buffers=True)["model.gltf"])

_TRI = b"v 0 0 0\nv 1 0 0\nv 0 1 0\n"
_PLY_HEAD = (
    b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
    b"element face 1\nproperty list uchar int vertex_indices\nend_header\n"
)


def _gltf(buffers_uri: str | None = None, **override) -> bytes:
    """A one-triangle glTF with an embedded buffer; ``override`` replaces top-level keys."""
    blob = struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0)
    uri = buffers_uri or "data:application/octet-stream;base64," + base64.b64encode(blob).decode()
    tree = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
        "accessors": [
            {
                "bufferView": 0,
                "componentType": 5126,
                "count": 3,
                "type": "VEC3",
                "min": [0, 0, 0],
                "max": [1, 1, 0],
            }
        ],
        "bufferViews": [{"buffer": 0, "byteLength": len(blob)}],
        "buffers": [{"byteLength": len(blob), "uri": uri}],
    }
    tree.update(override)
    return json.dumps(tree).encode()


def _glb(tree: dict, bin_chunk: bytes, length: int | None = None, json_len: int | None = None) -> bytes:
    js = json.dumps(tree).encode()
    js += b" " * (-len(js) % 4)
    bin_chunk += b"\0" * (-len(bin_chunk) % 4)
    body = struct.pack("<I4s", len(js) if json_len is None else json_len, b"JSON") + js
    body += struct.pack("<I4s", len(bin_chunk), b"BIN\0") + bin_chunk
    total = 12 + len(body)
    return struct.pack("<4sII", b"glTF", 2, total if length is None else length) + body


def _glb_with_external_uri() -> bytes:
    tree = json.loads(_gltf())
    tree["buffers"][0]["uri"] = "buffer.bin"
    return _glb(tree, b"")


def _stl_binary(triangles: list[list[float]]) -> bytes:
    out = b"\0" * 80 + struct.pack("<I", len(triangles))
    for t in triangles:
        out += struct.pack("<12fH", 0, 0, 1, *t, 0)
    return out


def _ply_binary_nan() -> bytes:
    head = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
    )
    verts = struct.pack("<9f", float("nan"), 0, 0, 1, 0, 0, 0, 1, 0)
    return head + verts + struct.pack("<B3i", 3, 0, 1, 2)


_RANDOM = noise(4096, "random")
_PLY_BIN_FACES_AT = _PLY_BIN.index(b"end_header\n") + len(b"end_header\n") + 8 * 12

BAD_MESHES: list[tuple[str, bytes, str, str]] = [
    # -- nothing / noise ---------------------------------------------------------------------------
    ("empty_bytes", b"", "empty.obj", "empty file"),
    ("random_bytes_no_name", _RANDOM, "upload", "unrecognized mesh format"),
    ("random_bytes_named_glb", _RANDOM, "model.glb", "missing 'gltf' magic"),
    ("random_bytes_named_gltf", _RANDOM, "model.gltf", "invalid gltf json"),
    ("random_bytes_named_obj", _RANDOM, "model.obj", "unexpected binary data"),
    ("random_bytes_named_ply", _RANDOM, "model.ply", "missing 'ply' magic"),
    ("random_bytes_named_stl", _RANDOM, "model.stl", "binary stl size mismatch"),
    ("random_bytes_named_off", _RANDOM, "model.off", "unexpected binary data"),
    # -- cut in half ----------------------------------------------------------------------------------
    (
        "obj_truncated",
        _cut_half(_OBJ),
        "box.obj",
        "no triangles",
    ),  # OBJ has no counts: lost faces are invisible
    ("ply_ascii_truncated", _cut_half(_PLY_ASCII), "box.ply", "truncated file"),
    ("ply_binary_truncated", _cut_half(_PLY_BIN), "box.ply", "corrupt or truncated"),
    ("stl_ascii_truncated", _cut_half(_STL_ASCII), "box.stl", "no closing 'endsolid'"),
    ("stl_binary_truncated", _cut_half(_STL_BIN), "box.stl", "binary stl size mismatch"),
    ("off_truncated", _cut_half(_OFF), "box.off", "truncated file"),
    ("glb_truncated", _cut_half(_GLB), "box.glb", "header claims"),
    ("gltf_truncated", _cut_half(_GLTF), "box.gltf", "invalid gltf json"),
    # -- random bytes in the middle -------------------------------------------------------------------
    ("obj_corrupt", _corrupt_middle(_OBJ, "obj"), "box.obj", "unexpected binary data"),
    ("ply_ascii_corrupt", _corrupt_middle(_PLY_ASCII, "ply"), "box.ply", "unexpected binary data"),
    (
        "ply_binary_corrupt_faces",
        _splice(_PLY_BIN, _PLY_BIN_FACES_AT, 48, "plyb"),
        "box.ply",
        "corrupt or truncated",
    ),
    ("stl_ascii_corrupt", _corrupt_middle(_STL_ASCII, "stl"), "box.stl", "unexpected binary data"),
    ("stl_binary_corrupt_header", _splice(_STL_BIN, 70, 20, "stlb"), "box.stl", "binary stl size mismatch"),
    ("off_corrupt", _corrupt_middle(_OFF, "off"), "box.off", "unexpected binary data"),
    ("glb_corrupt", _corrupt_middle(_GLB, "glb"), "box.glb", "invalid gltf json"),
    ("gltf_corrupt", _corrupt_middle(_GLTF, "gltf"), "box.gltf", "invalid gltf json"),
    # -- bad face indices -----------------------------------------------------------------------------
    ("obj_index_out_of_range", _TRI + b"f 1 2 9\n", "tri.obj", "face index 9 out of range"),
    ("obj_index_zero", _TRI + b"f 0 1 2\n", "tri.obj", "face index 0 is invalid"),
    (
        "obj_negative_index_out_of_range",
        _TRI + b"f -1 -2 -9\n",
        "tri.obj",
        "relative face index -9 out of range",
    ),
    (
        "obj_normal_index_out_of_range",
        _TRI + b"vn 0 0 1\nf 1//1 2//1 3//5\n",
        "tri.obj",
        "normal index 5 out of range",
    ),
    ("obj_malformed_face", _TRI + b"f 1 2 x\n", "tri.obj", "malformed face entry"),
    ("ply_negative_index", _PLY_HEAD + b"0 0 0\n1 0 0\n0 1 0\n3 0 1 -1\n", "tri.ply", "negative face index"),
    (
        "ply_index_out_of_range",
        _PLY_HEAD + b"0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n",
        "tri.ply",
        "face index 7 out of range",
    ),
    ("off_index_out_of_range", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 9\n", "tri.off", "face index"),
    # -- bad coordinates ------------------------------------------------------------------------------
    ("obj_nan", b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "nan.obj", "non-finite coordinate"),
    ("obj_inf", b"v 1e400 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "inf.obj", "non-finite coordinate"),
    ("obj_float32_overflow", b"v 1e39 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "big.obj", "float32 range"),
    ("ply_binary_nan", _ply_binary_nan(), "nan.ply", "non-finite coordinate"),
    (
        "stl_binary_inf",
        _stl_binary([[float("inf"), 0, 0, 1, 0, 0, 0, 1, 0]]),
        "inf.stl",
        "non-finite coordinate",
    ),
    # -- nothing to render ----------------------------------------------------------------------------
    ("obj_no_faces", _TRI, "points.obj", "no triangles"),
    ("obj_comments_only", b"# exported by nothing\n", "empty.obj", "no triangles"),
    ("obj_only_degenerate", _TRI + b"f 1 1 2\nf 1 2 2\n", "flat.obj", "degenerate"),
    (
        "ply_points_only",
        _PLY_HEAD.replace(b"element face 1", b"element face 0") + b"0 0 0\n1 0 0\n0 1 0\n",
        "points.ply",
        "no triangles",
    ),
    ("stl_ascii_empty", b"solid empty\nendsolid empty\n", "empty.stl", "no triangles"),
    ("stl_binary_zero_triangles", _stl_binary([]), "empty.stl", "no triangles"),
    (
        "gltf_points_only",
        _gltf(meshes=[{"primitives": [{"attributes": {"POSITION": 0}, "mode": 0}]}]),
        "points.gltf",
        "no triangles",
    ),
    # -- structural lies ------------------------------------------------------------------------------
    (
        "glb_header_claims_gigabytes",
        _GLB[:8] + struct.pack("<I", 4_000_000_000) + _GLB[12:],
        "big.glb",
        "header claims",
    ),
    (
        "glb_chunk_claims_gigabytes",
        _glb(json.loads(_gltf()), b"", json_len=3_000_000_000),
        "big.glb",
        "chunk 0 (json) claims",
    ),
    (
        "gltf_bufferless_accessor_huge",
        _gltf(accessors=[{"componentType": 5126, "count": 10**12, "type": "VEC3"}]),
        "big.gltf",
        "without a bufferview",
    ),
    (
        "gltf_bufferview_past_end",
        _gltf(bufferViews=[{"buffer": 0, "byteLength": 10**9}]),
        "big.gltf",
        "bufferview 0 ends at byte",
    ),
    ("gltf_meshopt_compressed", _gltf(extensionsRequired=["EXT_meshopt_compression"]), "c.gltf", "cannot decode"),
    ("gltf_version_1", _gltf(asset={"version": "1.0"}), "old.gltf", "unsupported gltf version"),
    ("gltf_not_an_object", b"[1, 2, 3]", "list.gltf", "top level is not an object"),
    ("ply_no_end_header", _PLY_HEAD.replace(b"end_header\n", b""), "head.ply", "no 'end_header'"),
    ("off_declares_more_faces", b"OFF\n3 5 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "tri.off", "truncated file"),
    # -- external references --------------------------------------------------------------------------
    ("gltf_uri_relative_file", _gltf("buffer.bin"), "ext.gltf", "uri 'buffer.bin' is not allowed"),
    (
        "gltf_uri_file_scheme",
        _gltf("file:///etc/passwd"),
        "ext.gltf",
        "uri 'file:///etc/passwd' is not allowed",
    ),
    (
        "gltf_uri_http",
        _gltf("http://example.com/x.bin"),
        "ext.gltf",
        "uri 'http://example.com/x.bin' is not allowed",
    ),
    ("gltf_uri_fake_base64", _gltf("http://example.com/base64,AAAA"), "ext.gltf", "is not allowed"),
    ("glb_uri_relative_file", _glb_with_external_uri(), "ext.glb", "uri 'buffer.bin' is not allowed"),
]


def _gltf_with_external_image() -> bytes:
    tree = json.loads(_gltf())
    tree["images"] = [{"uri": "file:///etc/passwd"}]
    tree["textures"] = [{"source": 0}]
    tree["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    tree["meshes"][0]["primitives"][0]["material"] = 0
    return json.dumps(tree).encode()


GOOD_MESHES: list[tuple[str, bytes, str, str, int]] = [
    ("ply_named_obj", _PLY_ASCII, "box.obj", "ply", 12),  # the extension lies: content wins
    ("binary_ply_named_stl", _PLY_BIN, "box.stl", "ply", 12),
    ("stl_binary_named_ply", _STL_BIN, "box.ply", "stl", 12),
    ("stl_ascii_named_off", _STL_ASCII, "box.off", "stl", 12),
    ("obj_named_glb", _OBJ, "box.glb", "obj", 12),
    ("glb_named_obj", _GLB, "box.obj", "glb", 12),
    ("gltf_no_name", _GLTF, "", "gltf", 12),
    ("off_no_name", _OFF, "", "off", 12),
    ("obj_relative_indices", _TRI + b"f -3 -2 -1\n", "rel.obj", "obj", 1),
    (
        "obj_relative_indices_interleaved",
        _TRI + b"f -3 -2 -1\n" + _TRI.replace(b"v 0", b"v 5") + b"f -3 -2 -1\n",
        "rel.obj",
        "obj",
        2,
    ),
    ("obj_one_degenerate_face", _TRI + b"v 2 0 0\nf 1 2 3\nf 1 2 4\n", "degenerate.obj", "obj", 1),
    ("obj_duplicate_vertices", _TRI + _TRI + b"f 1 2 3\nf 4 5 6\n", "dup.obj", "obj", 2),
    ("obj_unreferenced_nan_vertex", _TRI + b"v nan nan nan\nf 1 2 3\n", "nan-unused.obj", "obj", 1),
    ("obj_inline_comments", b"v 0 0 0 # origin\nv 1 0 0\nv 0 1 0\nf 1 2 3 # the -1st face\n", "c.obj", "obj", 1),
    (
        "obj_crlf_and_quads",
        b"v 0 0 0\r\nv 1 0 0\r\nv 1 1 0\r\nv 0 1 0\r\nf 1 2 3 4\r\n",
        "quad.obj",
        "obj",
        2,
    ),
    ("gltf_external_image_ignored", _gltf_with_external_image(), "tex.gltf", "gltf", 1),
    ("stl_binary_header_says_solid", b"solid trap" + _STL_BIN[10:], "box.stl", "stl", 12),
]
