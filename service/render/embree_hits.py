"""Closest hits on the scene the AO rays use (embree_native.NativeScene): ``rtcIntersect1`` a ray from compiled
(Numba) loops, for the tracer's primary rays (raytrace.Tracer's first hits: the reference's; rtao's points over a
level of detail, cpu_methods.traced_points). Through embreex they needed a second BVH of the mesh (~100 bytes a
triangle) and its ``run``'s buffers; the hit record's fields read here (Ng, u, v, primID, geomID) lead the
struct whatever Embree's build options, which change only its instance fields after them. The tests hold the
answers to embreex's, bit for bit (tests/unit/test_embree_native.py).
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from service.render.embree_native import NativeScene, available, call_ray1, ray1_buffer

_F32 = np.float32
_U64 = np.uint64


def closest(scene: NativeScene, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, ...]:
    """The closest hit of each ray (origins, directions (N, 3) float32, unbounded): tfar (N,) float32 (inf on
    a miss), primID (N,) int64 (-1 on a miss) and the hit's barycentric u, v (N,) float32, as embreex's
    ``run(..., output=True)`` gives them."""
    n = len(origins)
    tfar, u, v = np.full(n, np.inf, _F32), np.zeros(n, _F32), np.zeros(n, _F32)
    prim = np.full(n, -1, np.int64)
    closest_hits(scene.lib.intersect1, scene.handle, origins, directions, tfar, prim, u, v)
    return tfar, prim, u, v


class PixelRays(NamedTuple):
    """The primary rays of an image's pixels: pixel (r, c)'s camera-space ray is (col[c], row[r], -1) (the
    camera plane's point (col[c], row[r], 0), along -z, when orthographic); rot, t: camera-to-world."""

    width: int
    col: np.ndarray
    row: np.ndarray
    orthographic: bool
    rot: np.ndarray
    t: np.ndarray


def surface_points(
    scene: NativeScene,
    pixels: np.ndarray,
    rays: PixelRays,
    backstep: float,
    lift: float,
    vertex_normals: np.ndarray,
    out: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> None:
    """:func:`camera_surface_points` on this scene and its mesh, into ``out`` (points, normals, hit, smooth)."""
    vertices, faces = scene.mesh
    points, normals, hit, smooth = out
    w, col, row, ortho, rot, t = rays
    fn = scene.lib.intersect1
    camera_surface_points(fn, scene.handle, vertices, faces, pixels, w, col, row, ortho, rot, t, backstep, lift,
                          points, normals, hit, vertex_normals, smooth)  # fmt: skip


_INVALID = 0xFFFFFFFF  # RTC_INVALID_GEOMETRY_ID


@numba.njit(nogil=True, cache=True, inline="always")
def _intersect1(
    fn: int, scene: int, words: np.ndarray, lanes: np.ndarray, ptr: np.uint64, ox, oy, oz, dx, dy, dz
) -> bool:  # pragma: no cover - compiled
    """One unbounded ray (embreex's tfar 1e37) through rtcIntersect1 in the RTCRayHit ``words``: the RTCRay's
    12 words then the RTCHit's (Ng 12-14, u 15, v 16, primID 17, geomID 18, instID from 19 on: room for any
    build's instance fields). Whether it hit; the hit's tfar, u, v, primID are then in lanes 8, 15, 16 and
    word 17."""
    lanes[0], lanes[1], lanes[2], lanes[3] = ox, oy, oz, 0.0
    lanes[4], lanes[5], lanes[6], lanes[7] = dx, dy, dz, 0.0
    lanes[8] = _F32(1e37)
    words[9], words[10], words[11] = 0xFFFFFFFF, 0, 0  # mask, id, flags
    words[18], words[19] = _INVALID, _INVALID  # geomID, instID[0]
    call_ray1(_U64(fn), _U64(scene), ptr)
    return words[18] != _INVALID


@numba.njit(nogil=True, cache=True)
def closest_hits(
    fn: int,
    scene: int,
    orig: np.ndarray,
    dirs: np.ndarray,
    tfar: np.ndarray,
    prim: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
) -> None:  # pragma: no cover - compiled; embreex's run(output=True) is its twin
    """rtcIntersect1 for each ray (:func:`_intersect1`). Hits write tfar, prim, u, v; misses leave them."""
    words, lanes, ptr = ray1_buffer(44)
    for i in range(orig.shape[0]):
        o, d = orig[i], dirs[i]
        if _intersect1(fn, scene, words, lanes, ptr, o[0], o[1], o[2], d[0], d[1], d[2]):
            tfar[i], prim[i], u[i], v[i] = lanes[8], words[17], lanes[15], lanes[16]


@numba.njit(nogil=True, cache=True)
def camera_surface_points(
    fn: int,
    scene: int,
    vertices: np.ndarray,
    faces: np.ndarray,
    pixels: np.ndarray,
    width: int,
    col_ray: np.ndarray,
    row_ray: np.ndarray,
    orthographic: bool,
    rot: np.ndarray,
    t: np.ndarray,
    backstep: float,
    lift: float,
    points: np.ndarray,
    normals: np.ndarray,
    hit: np.ndarray,
    vertex_normals: np.ndarray,
    smooth: np.ndarray,
) -> None:  # pragma: no cover - compiled; cpu_methods.camera_points_numpy is its twin
    """For each pixel index k of ``pixels`` (row-major in an image ``width`` wide): the primary ray through
    its centre (col_ray, row_ray: the camera-space ray's x per column and y per row at z = -1; rot, t:
    camera-to-world) against the scene by rtcIntersect1 (:func:`_intersect1`), and where it hits (hit[k]),
    the surface point the AO rays leave: the hit rebuilt from its barycentrics on the triangle's float64
    corners, stepped back ``backstep`` along the ray, then ``lift`` along the triangle's unit normal turned
    towards the camera (normals[k]). Orthographic rays leave the pixel's point on the camera plane along -z.
    With per-vertex ``vertex_normals`` (V,3) (else a (0,3) array), smooth[k] is their interpolation at the
    hit, unit, facing the camera as the G-buffer's do (shaders/gbuffer.frag; the face's normal where they
    cancel)."""
    words, lanes, ptr = ray1_buffer(44)
    for k in range(pixels.shape[0]):
        r, c = pixels[k] // width, pixels[k] % width
        x, y = col_ray[c], row_ray[r]
        if orthographic:
            ox = rot[0, 0] * x + rot[0, 1] * y + t[0]
            oy = rot[1, 0] * x + rot[1, 1] * y + t[1]
            oz = rot[2, 0] * x + rot[2, 1] * y + t[2]
            dx, dy, dz = -rot[0, 2], -rot[1, 2], -rot[2, 2]
        else:
            ox, oy, oz = t[0], t[1], t[2]
            dx = rot[0, 0] * x + rot[0, 1] * y - rot[0, 2]
            dy = rot[1, 0] * x + rot[1, 1] * y - rot[1, 2]
            dz = rot[2, 0] * x + rot[2, 1] * y - rot[2, 2]
        length = np.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx / length, dy / length, dz / length
        hit[k] = _intersect1(fn, scene, words, lanes, ptr, ox, oy, oz, dx, dy, dz)
        if not hit[k]:
            continue
        f = words[17]
        u, v = np.float64(lanes[15]), np.float64(lanes[16])
        a, b, e = faces[f, 0], faces[f, 1], faces[f, 2]
        # float64 corners (a float32 vertex less a float64 is float64)
        ax, ay, az = np.float64(vertices[a, 0]), np.float64(vertices[a, 1]), np.float64(vertices[a, 2])
        e1x, e1y, e1z = vertices[b, 0] - ax, vertices[b, 1] - ay, vertices[b, 2] - az
        e2x, e2y, e2z = vertices[e, 0] - ax, vertices[e, 1] - ay, vertices[e, 2] - az
        nx, ny, nz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
        nl = np.sqrt(nx * nx + ny * ny + nz * nz)
        if nl > 0.0:
            nx, ny, nz = nx / nl, ny / nl, nz / nl
        if nx * dx + ny * dy + nz * dz > 0.0:
            nx, ny, nz = -nx, -ny, -nz
        normals[k, 0], normals[k, 1], normals[k, 2] = nx, ny, nz
        if vertex_normals.shape[0]:
            w0 = 1.0 - u - v
            sx = w0 * vertex_normals[a, 0] + u * vertex_normals[b, 0] + v * vertex_normals[e, 0]
            sy = w0 * vertex_normals[a, 1] + u * vertex_normals[b, 1] + v * vertex_normals[e, 1]
            sz = w0 * vertex_normals[a, 2] + u * vertex_normals[b, 2] + v * vertex_normals[e, 2]
            sl = np.sqrt(sx * sx + sy * sy + sz * sz)
            if sl > 1e-6:
                sx, sy, sz = sx / sl, sy / sl, sz / sl
            else:
                sx, sy, sz = nx, ny, nz
            if sx * dx + sy * dy + sz * dz > 0.0:
                sx, sy, sz = -sx, -sy, -sz
            smooth[k, 0], smooth[k, 1], smooth[k, 2] = sx, sy, sz
        points[k, 0] = ax + u * e1x + v * e2x - backstep * dx + lift * nx
        points[k, 1] = ay + u * e1y + v * e2y - backstep * dy + lift * ny
        points[k, 2] = az + u * e1z + v * e2z - backstep * dz + lift * nz


def warm_up() -> None:
    """Compile (or load from Numba's cache) the loops, with a one-triangle scene."""
    if not available():
        return
    scene = NativeScene(np.float32([[0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.int32([[0, 1, 2]]))
    o = np.float32([[0.2, 0.2, 1.0]])
    closest(scene, o, np.float32([[0, 0, -1]]))
    f64, one = np.zeros((1, 3)), np.zeros(1)
    pixel, hit = np.zeros(1, np.int64), np.zeros(1, bool)
    vn = np.zeros((1, 3), _F32)  # as cpu_methods.camera_points passes them: float32, a mesh's own
    rays = PixelRays(1, one, one, False, np.eye(3), f64[0])
    surface_points(scene, pixel, rays, 0.0, 0.0, vn, (f64, f64.copy(), hit, f64.copy()))
