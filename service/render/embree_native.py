"""Embree 4 called directly: the scene built through ``ctypes``, the occlusion rays traced from compiled
(Numba) loops, on the very library that embreex ships (its wheel's ``libembree4``), so results are Embree's.

Why not embreex alone (4.4.0.post1): its ``TriangleMesh`` copies vertices and indices with Python-level
indexing of untyped arrays, 105 of the 130 ms a 70k-triangle scene took to build (the BVH itself: 22 ms; the
Stanford bunny, 2-core EPYC); and its ``run`` needs every ray in a float32 buffer, 24 bytes written and read
again a ray. Here the buffers are Embree's own (``rtcSetNewGeometryBuffer``, filled by one NumPy copy each)
and :func:`occlusion_ao` makes a point's rays (``ray_kernels.occlusion_rays``, bit for bit) in an L2-sized
batch, traces them eight at a time (``rtcOccluded8``: neighbouring points' rays; 15-25% over one ray a call
on the bunny's 2.3 M rays) and keeps only the open fraction.

With ``robust`` (embreex's own flag, ``RTC_SCENE_FLAG_ROBUST``), the default build quality, the same vertex
layout (16-byte stride) and ``tnear`` 0, an occlusion query answers what embreex's does; the tests hold the two
equal ray for ray. Without it (rtao's scenes in the render worker: cpu_methods.TracerCache), Embree's faster
intersection: the 493k AO rays of the default's 512² frame of the bunny on a floor (bench view
stanford-bunny/front) 23.1-23.5 -> 27.1-27.5 M rays/s on two threads (two interleaved runs). It answers
otherwise only for rays that start on a surface (robust mode sees that surface at t = 0; the service lifts
every origin off it), and for a rare ray that slips between two triangles at their shared edge, towards
open: the 54 bench views at 256² (rtao, 256 rays) differ in 9 pixels by one ray each, and not at all with
the default's 16 (tests/unit/test_embree_native.py). The bakes keep robust mode: their points sit on the
mesh's vertices, whose rays leave along the faces that meet there, and per-vertex bakes of the six shared
meshes (256 rays, on a ground) came out the same but for one Suzanne vertex 17 rays more open (0.066), for
15-20% less time.

Closest hits (the tracer's primary rays) are service/render/embree_hits.py's, on the same scene; ``run`` with
``query='INTERSECT'`` or ``output`` still goes to an embreex scene, built on first use.

:func:`available` is false (and the tracer keeps to embreex) where the library cannot be found or is not
Embree 4; ``SSAO_EMBREE_NATIVE=false`` (service.settings) turns this module off.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import glob
import os
import threading
from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from service.render import ray_kernels
from service.settings import get_settings

_ROBUST = 1 << 2  # RTC_SCENE_FLAG_ROBUST
_TRIANGLE = 0  # RTC_GEOMETRY_TYPE_TRIANGLE
_INDEX, _VERTEX = 0, 1  # RTC_BUFFER_TYPE_*
_UINT3, _FLOAT3 = 0x5003, 0x9003  # RTC_FORMAT_*
_VERSION_MAJOR = 1  # RTC_DEVICE_PROPERTY_VERSION_MAJOR
_F32 = np.float32
_U64 = np.uint64
_P = ctypes.c_void_p

# Points a batch in occlusion_ao: 2048 rays' origins and directions (48 KiB) stay in L2 between being made and
# being traced.
BATCH_RAYS = 2048


class _Library:
    def __init__(self, path: str) -> None:
        lib = ctypes.CDLL(path)

        def fn(name: str, res: Any, *args: Any) -> Any:
            f = getattr(lib, name)
            f.restype, f.argtypes = res, list(args)
            return f

        self.new_device = fn("rtcNewDevice", _P, ctypes.c_char_p)
        self.device_property = fn("rtcGetDeviceProperty", ctypes.c_ssize_t, _P, ctypes.c_int)
        self.device_error = fn("rtcGetDeviceError", ctypes.c_int, _P)
        self.new_scene = fn("rtcNewScene", _P, _P)
        self.scene_flags = fn("rtcSetSceneFlags", None, _P, ctypes.c_int)
        self.new_geometry = fn("rtcNewGeometry", _P, _P, ctypes.c_int)
        self.new_buffer = fn(
            "rtcSetNewGeometryBuffer",
            _P,
            _P,
            ctypes.c_int,
            ctypes.c_uint,
            ctypes.c_int,
            ctypes.c_size_t,
            ctypes.c_size_t,
        )
        self.commit_geometry = fn("rtcCommitGeometry", None, _P)
        self.attach = fn("rtcAttachGeometry", ctypes.c_uint, _P, _P)
        self.release_geometry = fn("rtcReleaseGeometry", None, _P)
        self.commit_scene = fn("rtcCommitScene", None, _P)
        self.release_scene = fn("rtcReleaseScene", None, _P)
        self.occluded1 = int(ctypes.cast(lib.rtcOccluded1, _P).value or 0)
        self.intersect1 = int(ctypes.cast(lib.rtcIntersect1, _P).value or 0)  # embree_hits' loops
        self.occluded8 = int(ctypes.cast(lib.rtcOccluded8, _P).value or 0)
        self.device = self.new_device(None)
        if not self.device:
            raise OSError("rtcNewDevice failed")
        major = self.device_property(self.device, _VERSION_MAJOR)
        if major != 4:
            raise OSError(f"{path} is Embree {major}, not 4")
        self.path = path


def _candidates() -> list[str]:
    """The libembree4 beside embreex's extension modules (auditwheel: embreex.libs, delocate: .dylibs), then
    the system's."""
    out: list[str] = []
    try:
        import embreex

        pkg = os.path.dirname(embreex.__file__)
        for folder in (os.path.join(os.path.dirname(pkg), "embreex.libs"), os.path.join(pkg, ".dylibs"), pkg):
            out += sorted(glob.glob(os.path.join(folder, "libembree4*")))
    except ImportError:
        pass
    system = ctypes.util.find_library("embree4")
    if system:
        out.append(system)
    return out


_LIB: _Library | None = None
_WHY: str | None = None
_LOCK = threading.Lock()
_LOADED = False


def _library() -> _Library | None:
    global _LIB, _WHY, _LOADED
    with _LOCK:
        if not _LOADED:
            _LOADED = True
            if not get_settings().embree_native:
                _WHY = "SSAO_EMBREE_NATIVE is off"
            else:
                errors = []
                for path in _candidates():
                    try:
                        _LIB = _Library(path)
                        break
                    except (OSError, AttributeError) as exc:
                        errors.append(f"{path}: {exc}")
                if _LIB is None:
                    _WHY = "; ".join(errors) or "no libembree4 found"
        return _LIB


def available() -> bool:
    return _library() is not None


def unavailable_reason() -> str | None:
    _library()
    return _WHY


class NativeScene:
    """One committed Embree triangle scene. ``run`` answers ``query='OCCLUDED'`` itself (embreex's convention:
    int32 0 = hit, -1 = miss) and hands anything else to an embreex scene of the same mesh, built once."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, robust: bool = True) -> None:
        lib = _library()
        if lib is None:
            raise RuntimeError(f"native Embree unavailable: {_WHY}")
        self.lib = lib
        self.robust = robust
        self.mesh = (vertices, faces)  # as Embree was given them (float32, int32)
        self._embreex: Any = None
        self._embreex_lock = threading.Lock()
        self.handle = 0
        scene = lib.new_scene(lib.device)
        if not scene:
            raise MemoryError("rtcNewScene failed")
        self.handle = int(scene)
        lib.scene_flags(scene, _ROBUST if robust else 0)
        geom = lib.new_geometry(lib.device, _TRIANGLE)
        nv, nf = len(vertices), len(faces)
        vbuf = lib.new_buffer(geom, _VERTEX, 0, _FLOAT3, 16, nv)
        ibuf = lib.new_buffer(geom, _INDEX, 0, _UINT3, 12, nf)
        if not (geom and vbuf and ibuf):
            raise MemoryError("Embree could not allocate the mesh's buffers")
        vview = np.ctypeslib.as_array((ctypes.c_float * (4 * nv)).from_address(vbuf)).reshape(nv, 4)
        vview[:, :3] = vertices
        vview[:, 3] = 0.0
        np.ctypeslib.as_array((ctypes.c_uint32 * (3 * nf)).from_address(ibuf)).reshape(nf, 3)[:] = faces
        lib.commit_geometry(geom)
        lib.attach(scene, geom)
        lib.release_geometry(geom)
        lib.commit_scene(scene)
        code = lib.device_error(lib.device)
        if code:
            raise RuntimeError(f"Embree error {code} while building the scene")

    def __del__(self) -> None:
        if getattr(self, "handle", 0):
            self.lib.release_scene(self.handle)
            self.handle = 0

    def run(
        self,
        origins: np.ndarray,
        directions: np.ndarray,
        dists: Any = None,
        query: str = "INTERSECT",
        output: Any = None,
    ) -> Any:
        if query == "OCCLUDED" and not output:
            n = len(origins)
            tfar = np.broadcast_to(np.asarray(1e37 if dists is None else dists, dtype=np.float32), (n,))
            hits = np.empty(n, dtype=np.int32)
            occluded_rays(self.lib.occluded1, self.handle, origins, directions, tfar, hits)
            return hits
        return self._closest().run(origins, directions, dists=dists, query=query, output=output)

    def _closest(self) -> Any:
        with self._embreex_lock:
            if self._embreex is None:
                from embreex import mesh_construction, rtcore_scene

                scene = rtcore_scene.EmbreeScene()
                mesh_construction.TriangleMesh(scene, *self.mesh)
                one = np.zeros((1, 3), dtype=np.float32)
                scene.run(one, one + np.float32([0, 0, 1]), query="OCCLUDED")  # commit here, not in a race
                self._embreex = scene
            return self._embreex

    def occlusion_ao(self, *args: Any) -> None:
        """:func:`occlusion_ao` on this scene (the arguments after ``scene``)."""
        occlusion_ao(self.lib.occluded8, self.handle, *args)


# --------------------------------------------------------------------------------------------------
# compiled loops
# --------------------------------------------------------------------------------------------------


@intrinsic
def _call_occluded8(typingctx, fn, valid, scene, ray):  # type: ignore[no-untyped-def]  # pragma: no cover
    """rtcOccluded8(valid, scene, ray, NULL) through the function's address (a run-time argument, so the
    compiled loops stay cacheable)."""
    sig = types.void(types.uint64, types.uint64, types.uint64, types.uint64)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        f, v, s, r = args
        i8p = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i8p, i8p, i8p])
        ptr = builder.inttoptr(f, fnty.as_pointer())
        cast = [builder.inttoptr(x, i8p) for x in (v, s, r)]
        builder.call(ptr, [*cast, ir.Constant(i8p, None)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def call_ray1(typingctx, fn, scene, ray):  # type: ignore[no-untyped-def]  # pragma: no cover
    """rtcOccluded1(scene, ray, NULL) (or rtcIntersect1(scene, rayhit, NULL), of the same signature) through
    the function's address."""
    sig = types.void(types.uint64, types.uint64, types.uint64)

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        f, s, r = args
        i8p = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i8p, i8p])
        ptr = builder.inttoptr(f, fnty.as_pointer())
        builder.call(ptr, [builder.inttoptr(s, i8p), builder.inttoptr(r, i8p), ir.Constant(i8p, None)])
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(nogil=True, cache=True)
def _packet() -> tuple[np.ndarray, np.ndarray, np.uint64, np.uint64]:  # pragma: no cover - compiled
    """An RTCRay8 (12 x 8 lanes, SoA; mask all ones, id and flags 0) and its valid mask, both 32-byte aligned
    as Embree requires: the ray's lanes as float32, the valid mask, and the two addresses."""
    buf = np.zeros(96 + 8 + 8, np.uint32)
    addr = buf.ctypes.data
    off = ((32 - addr % 32) % 32) // 4
    words = buf[off : off + 96]
    valid = buf[off + 96 : off + 104]
    for k in range(8):
        words[72 + k] = 0xFFFFFFFF  # mask: every geometry
    return words.view(np.float32), valid, _U64(addr + off * 4), _U64(addr + (off + 96) * 4)


@numba.njit(nogil=True, cache=True, inline="always")
def _trace8(
    fn: np.uint64,
    scene: np.uint64,
    lanes: np.ndarray,
    valid: np.ndarray,
    ray_ptr: np.uint64,
    valid_ptr: np.uint64,
    orig: np.ndarray,
    dirs: np.ndarray,
    first: int,
    count: int,
    tfar: np.ndarray,
) -> None:  # pragma: no cover - compiled
    """Rays [first, first + count) (count <= 8) of orig/dirs into the packet and through rtcOccluded8; a lane
    comes back occluded when its tfar is -inf. Lanes past count repeat the last ray, masked off."""
    for k in range(8):
        i = first + min(k, count - 1)
        lanes[k] = orig[i, 0]
        lanes[8 + k] = orig[i, 1]
        lanes[16 + k] = orig[i, 2]
        lanes[24 + k] = 0.0  # tnear
        lanes[32 + k] = dirs[i, 0]
        lanes[40 + k] = dirs[i, 1]
        lanes[48 + k] = dirs[i, 2]
        lanes[56 + k] = 0.0  # time
        lanes[64 + k] = tfar[i]
        valid[k] = 0xFFFFFFFF if k < count else 0
    _call_occluded8(fn, valid_ptr, scene, ray_ptr)


@numba.njit(nogil=True, cache=True)
def ray1_buffer(words: int) -> tuple[np.ndarray, np.ndarray, np.uint64]:  # pragma: no cover - compiled
    """``words`` uint32 words, 16-byte aligned as Embree requires of an RTCRay or RTCRayHit, for one ray a
    call: the words, the same as float32 lanes, and their address."""
    buf = np.zeros(words + 4, np.uint32)
    addr = buf.ctypes.data
    off = ((16 - addr % 16) % 16) // 4
    out = buf[off : off + words]
    return out, out.view(np.float32), _U64(addr + off * 4)


@numba.njit(nogil=True, cache=True)
def occluded_rays(
    fn: int, scene: int, orig: np.ndarray, dirs: np.ndarray, tfar: np.ndarray, hits: np.ndarray
) -> None:  # pragma: no cover - compiled; embreex's run(query='OCCLUDED') is its twin
    """hits[i] = 0 where ray i (orig, dirs (N, 3) float32, length tfar[i]) is occluded, else -1; one ray a
    call (rtcOccluded1), as embreex: Embree's packets answer a ray of length 0 from a surface differently
    (open, where one ray at a time reports it occluded), and callers of ``run`` may pass any length."""
    words, lanes, ptr = ray1_buffer(12)
    for i in range(orig.shape[0]):
        lanes[0], lanes[1], lanes[2], lanes[3] = orig[i, 0], orig[i, 1], orig[i, 2], 0.0
        lanes[4], lanes[5], lanes[6], lanes[7] = dirs[i, 0], dirs[i, 1], dirs[i, 2], 0.0
        lanes[8] = tfar[i]
        words[9], words[10], words[11] = 0xFFFFFFFF, 0, 0  # mask, id, flags
        call_ray1(_U64(fn), _U64(scene), ptr)
        hits[i] = 0 if lanes[8] < _F32(0.0) else -1


@numba.njit(nogil=True, cache=True)
def occlusion_ao(
    fn: int,
    scene: int,
    points: np.ndarray,
    normals: np.ndarray,
    offset: float,
    shift: np.ndarray,
    cos_a: np.ndarray,
    sin_a: np.ndarray,
    base_u: np.ndarray,
    cos_phi: np.ndarray,
    sin_phi: np.ndarray,
    radius: float,
    start: int,
    stop: int,
    index: np.ndarray,
    out: np.ndarray,
) -> None:  # pragma: no cover - compiled; occlusion_rays + embreex's run + open_fraction are its twin
    """out[k] for k in [start, stop): the open fraction of the rays ray_kernels.occlusion_rays makes for
    point k, or for point index[k] with a non-empty ``index`` (the same arguments), each of length ``radius``.

    A packet takes the next 8 rays of the batch, across points: with a point's own rays alone, a pattern of
    4 (a phased trace's first part, cpu_methods.phased_ao) half-filled its packets and cost 0.68x the time
    of 8 (512² bunny, 188k points)."""
    rays = base_u.shape[0]
    batch = max(1, BATCH_RAYS // rays)
    orig = np.empty((batch * rays, 3), _F32)
    dirs = np.empty((batch * rays, 3), _F32)
    tfar = np.full(batch * rays, _F32(radius), _F32)
    n_open = np.zeros(batch, np.int64)
    lanes, valid, ray_ptr, valid_ptr = _packet()
    n_rays = _F32(rays)
    for s in range(start, stop, batch):
        e = min(stop, s + batch)
        ray_kernels.occlusion_rays(
            points, normals, offset, shift, cos_a, sin_a, base_u, cos_phi, sin_phi, s, e, index, orig, dirs
        )
        n_open[:] = 0
        total = (e - s) * rays
        for j in range(0, total, 8):
            count = min(8, total - j)
            _trace8(_U64(fn), _U64(scene), lanes, valid, ray_ptr, valid_ptr, orig, dirs, j, count, tfar)
            for k in range(count):
                if not lanes[64 + k] < _F32(0.0):
                    n_open[(j + k) // rays] += 1
        for i in range(e - s):
            out[s + i] = _F32(n_open[i]) / n_rays


def warm_up() -> None:
    """Compile (or load from Numba's cache) the loops, with a one-triangle scene."""
    if not available():
        return
    scene = NativeScene(np.float32([[0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.int32([[0, 1, 2]]))
    o = np.float32([[0.2, 0.2, 1.0]])
    scene.run(o, np.float32([[0, 0, -1]]), dists=np.float32([2.0]), query="OCCLUDED")
    f1 = np.zeros(1, _F32)
    scene.occlusion_ao(
        np.float64([[0.2, 0.2, 1.0]]),
        np.float64([[0.0], [0.0], [-1.0]]),
        1e-6,
        f1,
        f1 + 1,
        f1,
        f1 + 0.5,
        f1 + 1,
        f1,
        2.0,
        0,
        1,
        np.zeros(0, np.int64),
        f1.copy(),
    )
