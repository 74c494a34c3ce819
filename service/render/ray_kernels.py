"""The per-ray and per-pixel loops of the CPU ray tracer (service/raytrace.py, service/render/cpu_methods.py),
compiled with Numba, each beside its NumPy twin that the tests hold it to, bit for bit.

Why compiled: Embree traces an occlusion ray of a small scene in ~50-70 ns of one core, so whatever makes the
ray must cost a few ns to keep the pass near Embree's rate. NumPy needs ~25 whole-array passes a ray
(CP shift, two square roots, the frame product, the origin copy): ~10 ns a ray plus ~40 ns a point, which
held rtao at 0.6-0.75 of raw Embree on the Cornell box. The compiled loop costs ~3 ns a ray (measured on this
2-core Xeon, 8 rays a point, bench/limits.py). The kernels use the same float32 operations in the same order
as the twins (no fastmath, so no reassociation or fused multiply-adds), hence the bit-identical results.

Layout: point-major, ray j of the chunk's point i at row i * rays + j, so that consecutive rays share an
origin (Embree's traversal of one point's rays touches the same nodes).
"""

from __future__ import annotations

import numba
import numpy as np

from service.render import packing

_F32 = np.float32


@numba.njit(nogil=True, cache=True)
def occlusion_rays(
    points: np.ndarray,
    normals: np.ndarray,
    offset: float,
    shift: np.ndarray,
    cos_a: np.ndarray,
    sin_a: np.ndarray,
    base_u: np.ndarray,
    cos_phi: np.ndarray,
    sin_phi: np.ndarray,
    start: int,
    stop: int,
    index: np.ndarray,
    orig_out: np.ndarray,
    dir_out: np.ndarray,
) -> None:  # pragma: no cover - compiled; occlusion_rays_numpy is its twin
    """Cosine-distributed occlusion rays of points [start, stop) into orig_out/dir_out (m, 3) float32; with a
    non-empty (K,) int64 ``index``, of points index[start:stop] (a phased trace's second part,
    cpu_methods.phased_ao, reads the first part's arrays in place instead of gathering a copy).

    points (N,3) float64, normals (3,N) float64 unit rows: each ray starts at point + offset * normal (in
    float64, then rounded to float32: the self-hit offset is far below float32's step at the coordinates);
    the frame is built from the normal rounded to float32. shift, cos_a, sin_a (N,) float32: each point's
    Cranley-Patterson shift of the radial coordinate and the rotation of its tangent frame; base_u, cos_phi,
    sin_phi (rays,) float32: the Hammersley disk pattern (ray_pattern.hammersley_disk)."""
    rays = base_u.shape[0]
    one = _F32(1.0)
    xs, ys, zs = np.empty(rays, _F32), np.empty(rays, _F32), np.empty(rays, _F32)
    indexed = index.shape[0] > 0
    for i in range(stop - start):
        p = index[start + i] if indexed else start + i
        nx = _F32(normals[0, p])
        ny = _F32(normals[1, p])
        nz = _F32(normals[2, p])
        # Duff et al. 2017 basis about n, then rotated by the point's angle (ray_pattern.frame_rows)
        sign = one if nz >= _F32(0.0) else -one
        a = -one / (sign + nz)
        b = nx * ny * a
        t0 = one + sign * nx * nx * a
        t1 = sign * b
        t2 = -sign * nx
        b0 = b
        b1 = sign + ny * ny * a
        b2 = -ny
        c = cos_a[p]
        s = sin_a[p]
        tx = c * t0 + s * b0
        ty = c * t1 + s * b1
        tz = c * t2 + s * b2
        bx = c * b0 - s * t0
        by = c * b1 - s * t1
        bz = c * b2 - s * t2
        ox = _F32(points[p, 0] + offset * normals[0, p])
        oy = _F32(points[p, 1] + offset * normals[1, p])
        oz = _F32(points[p, 2] + offset * normals[2, p])
        sh = shift[p]
        # The disk point and its lift first, in a loop over the rays alone, then the frame product into the
        # interleaved (m, 3) rows (3.7 -> 3.0 ns a ray against one loop doing both).
        for j in range(rays):
            u = base_u[j] + sh
            u = u - one if u >= one else u  # CP shift mod 1; in [0, 1) so z > 0
            r = np.sqrt(u)
            xs[j] = r * cos_phi[j]
            ys[j] = r * sin_phi[j]
            zs[j] = np.sqrt(one - u)  # Malley: lift the disk point to the hemisphere
        for j in range(rays):
            x, y, z = xs[j], ys[j], zs[j]
            row = i * rays + j
            dir_out[row, 0] = x * tx + y * bx + z * nx
            dir_out[row, 1] = x * ty + y * by + z * ny
            dir_out[row, 2] = x * tz + y * bz + z * nz
            orig_out[row, 0] = ox
            orig_out[row, 1] = oy
            orig_out[row, 2] = oz


def occlusion_rays_numpy(
    points: np.ndarray,
    normals: np.ndarray,
    offset: float,
    shift: np.ndarray,
    cos_a: np.ndarray,
    sin_a: np.ndarray,
    base_u: np.ndarray,
    cos_phi: np.ndarray,
    sin_phi: np.ndarray,
    start: int,
    stop: int,
    index: np.ndarray,
    orig_out: np.ndarray,
    dir_out: np.ndarray,
) -> None:
    """NumPy twin of :func:`occlusion_rays` (the same float32 operations in the same order)."""
    rays, k = len(base_u), stop - start
    one = _F32(1.0)
    sel = index[start:stop] if len(index) else np.arange(start, stop)
    nx, ny, nz = (normals[c, sel].astype(_F32) for c in range(3))
    sign = np.where(nz >= 0, one, -one)
    a = -one / (sign + nz)
    b = nx * ny * a
    t = (one + sign * nx * nx * a, sign * b, -sign * nx)
    bt = (b, sign + ny * ny * a, -ny)
    c, s = cos_a[sel], sin_a[sel]
    tangent = [c * t[i] + s * bt[i] for i in range(3)]
    bitangent = [c * bt[i] - s * t[i] for i in range(3)]
    u = base_u[None, :] + shift[sel, None]  # (k, rays)
    u = np.where(u >= one, u - one, u)
    r = np.sqrt(u)
    x, y = r * cos_phi[None, :], r * sin_phi[None, :]
    z = np.sqrt(one - u)
    d = dir_out[: k * rays].reshape(k, rays, 3)
    for i, n_i in enumerate((nx, ny, nz)):
        d[:, :, i] = x * tangent[i][:, None] + y * bitangent[i][:, None] + z * n_i[:, None]
    origins = (points[sel] + offset * normals[:, sel].T).astype(_F32)
    orig_out[: k * rays].reshape(k, rays, 3)[:] = origins[:, None, :]


_U64 = np.uint64


@numba.njit(nogil=True, cache=True)
def _splitmix64(x: np.uint64) -> np.uint64:  # pragma: no cover - compiled; ray_pattern.splitmix64 is its twin
    z = x + _U64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> _U64(30))) * _U64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> _U64(27))) * _U64(0x94D049BB133111EB)
    return z ^ (z >> _U64(31))


@numba.njit(nogil=True, cache=True)
def point_randoms(
    ids: np.ndarray, key: np.uint64, start: int, stop: int, shift_out: np.ndarray, angle_out: np.ndarray
) -> None:  # pragma: no cover - compiled; ray_pattern.point_randoms is its twin
    """shift_out/angle_out[start:stop] = ray_pattern.point_randoms(seed, ids[start:stop]), key = the seed's
    hash: the radial CP shift in [0, 1) and the frame rotation in [0, 2pi), float32, from the top 24 bits."""
    scale = _F32(1.0 / (1 << 24))
    two_pi = _F32(2.0 * np.pi)
    for p in range(start, stop):
        h1 = _splitmix64(_U64(ids[p]) ^ key)
        h2 = _splitmix64(h1)
        shift_out[p] = _F32(h1 >> _U64(40)) * scale
        angle_out[p] = _F32(h2 >> _U64(40)) * scale * two_pi


@numba.njit(nogil=True, cache=True)
def screen_randoms(
    ids: np.ndarray,
    width: int,
    c: float,
    s: float,
    offsets: tuple[float, float],
    start: int,
    stop: int,
    shift_out: np.ndarray,
    angle_out: np.ndarray,
) -> None:  # pragma: no cover - compiled; ray_pattern.screen_randoms is its twin
    """shift_out/angle_out[start:stop] = ray_pattern.screen_randoms(seed, ids[start:stop], width); c, s and
    offsets: ray_pattern.screen_terms(seed)."""
    scale = _F32(1.0 / (1 << 24))
    two_pi = _F32(2.0 * np.pi)
    for p in range(start, stop):
        x = float(ids[p] % width)
        y = float(ids[p] // width)
        u = s * x + c * y + offsets[0]
        v = c * x - s * y + offsets[1]
        shift_out[p] = _F32(np.floor((u - np.floor(u)) * (1 << 24))) * scale
        angle_out[p] = _F32(np.floor((v - np.floor(v)) * (1 << 24))) * scale * two_pi


@numba.njit(nogil=True, cache=True)
def unit_rows(
    points: np.ndarray, normals: np.ndarray, start: int, stop: int, rows_out: np.ndarray
) -> int:  # pragma: no cover - compiled; unit_rows_numpy is its twin
    """rows_out[:, p] = normals[p] / |normals[p]| for p in [start, stop) (points, normals (N, 3) float64,
    rows_out (3, N)); 0, or 1 where a point is not finite, 2 where a normal is not finite or zero (its row
    then 0). In the tracer's chunks: the whole-array NumPy checks and division ran serial, 2-3 ms at 190-255k
    points, a tenth of the phased trace of a 512² view."""
    bad = 0
    for p in range(start, stop):
        if not (np.isfinite(points[p, 0]) and np.isfinite(points[p, 1]) and np.isfinite(points[p, 2])):
            bad = 1
        x, y, z = normals[p, 0], normals[p, 1], normals[p, 2]
        length = np.sqrt(x * x + y * y + z * z)
        if np.isfinite(length) and length > 0.0:
            rows_out[0, p], rows_out[1, p], rows_out[2, p] = x / length, y / length, z / length
        else:
            rows_out[0, p], rows_out[1, p], rows_out[2, p] = 0.0, 0.0, 0.0
            bad = 2 if bad == 0 else bad
    return bad


def unit_rows_numpy(points: np.ndarray, normals: np.ndarray, start: int, stop: int, rows_out: np.ndarray) -> int:
    """NumPy twin of :func:`unit_rows`."""
    p, v = points[start:stop], normals[start:stop]
    length = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])
    good = np.isfinite(length) & (length > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        rows_out[:, start:stop] = np.where(good, v.T / length, 0.0)
    return 1 if not np.isfinite(p).all() else 0 if good.all() else 2


@numba.njit(nogil=True, cache=True)
def window_need(
    mask: np.ndarray, first: np.ndarray, side: int, need_out: np.ndarray
) -> int:  # pragma: no cover - compiled; window_need_numpy is its twin
    """The phased trace's decision (cpu_methods.phased_ao): the positions k, in need_out[:count] (ascending),
    of the surface pixels of ``mask`` (H, W) with some pixel of the side x side window about them whose
    first-part AO ``first`` (M,) (row-major over the mask) is under 1. Separable counts (a row's window, then a
    column's); scipy's maximum_filter and the masks about it took 0.8-3 ms serial at 65-262k pixels."""
    h, w = mask.shape
    r = side // 2
    seen = np.zeros((h, w), np.int32)
    k = 0
    for y in range(h):
        for x in range(w):
            if mask[y, x]:
                if first[k] < _F32(1.0):
                    seen[y, x] = 1
                k += 1
    rows = np.zeros((h, w), np.int32)  # seen pixels within r along the row
    for y in range(h):
        run = 0
        for x in range(min(r, w)):
            run += seen[y, x]
        for x in range(w):
            if x + r < w:
                run += seen[y, x + r]
            rows[y, x] = run
            if x - r >= 0:
                run -= seen[y, x - r]
    col = np.zeros(w, np.int32)
    for y in range(min(r, h)):
        for x in range(w):
            col[x] += rows[y, x]
    k = 0
    count = 0
    for y in range(h):
        if y + r < h:
            for x in range(w):
                col[x] += rows[y + r, x]
        for x in range(w):
            if mask[y, x]:
                if col[x] > 0:
                    need_out[count] = k
                    count += 1
                k += 1
        if y - r >= 0:
            for x in range(w):
                col[x] -= rows[y - r, x]
    return count


def window_need_numpy(mask: np.ndarray, first: np.ndarray, side: int, need_out: np.ndarray) -> int:
    """NumPy twin of :func:`window_need` (scipy's maximum_filter)."""
    from scipy.ndimage import maximum_filter

    seen = np.zeros(mask.shape, dtype=bool)
    seen[mask] = first < 1.0
    need = np.flatnonzero(maximum_filter(seen, size=side, mode="constant")[mask])
    need_out[: len(need)] = need
    return len(need)


@numba.njit(nogil=True, cache=True)
def open_fraction(hits: np.ndarray, rays: int, out: np.ndarray, start: int) -> None:  # pragma: no cover
    """out[start + i] = fraction of point i's rays that Embree's OCCLUDED query missed (-1 = miss, 0 = hit),
    in the point-major layout of :func:`occlusion_rays`."""
    n_rays = _F32(rays)
    for i in range(hits.shape[0] // rays):
        n = 0
        for j in range(rays):
            if hits[i * rays + j] < 0:
                n += 1
        out[start + i] = _F32(n) / n_rays


def open_fraction_numpy(hits: np.ndarray, rays: int, out: np.ndarray, start: int) -> None:
    """NumPy twin of :func:`open_fraction`."""
    k = len(hits) // rays
    out[start : start + k] = np.count_nonzero(hits.reshape(k, rays) < 0, axis=1).astype(_F32) / _F32(rays)


@numba.njit(nogil=True, cache=True)
def surface_points(
    word: np.ndarray,
    col_ray: np.ndarray,
    row_ray: np.ndarray,
    far: float,
    rot: np.ndarray,
    t: np.ndarray,
    normal_table: np.ndarray,
    lift: float,
    points_out: np.ndarray,
    normals_out: np.ndarray,
) -> None:  # pragma: no cover - compiled; surface_points_numpy is its twin
    """World positions and unit normals (M,3) float64 of the surface texels of a camera-encoded G-buffer, in
    row-major order (np.nonzero's): word (H,W) uint32 little-endian texels R | G << 8 | B << 16 | A << 24
    (depth code B << 8 | A, 65535 = background); col_ray, row_ray: the far-plane ray's x per column and y per
    row (packing.view_rays * far); rot, t: camera-to-world; normal_table (65536, 3): the unit normal of each
    (R, G) pair, index R | G << 8 (cpu_methods._normal_table); each point moved ``lift`` along its normal."""
    h, w = word.shape
    i = 0
    for r in range(h):
        for c in range(w):
            texel = word[r, c]
            code = ((texel >> 8) & 0xFF00) | (texel >> 24)
            if code == 0xFFFF:
                continue
            d = np.float64(code) / 65535.0 * far / far
            px = col_ray[c] * d
            py = row_ray[r] * d
            pz = -far * d
            rg = texel & 0xFFFF
            nx = normal_table[rg, 0]
            ny = normal_table[rg, 1]
            nz = normal_table[rg, 2]
            for k in range(3):
                wn = rot[k, 0] * nx + rot[k, 1] * ny + rot[k, 2] * nz
                points_out[i, k] = rot[k, 0] * px + rot[k, 1] * py + rot[k, 2] * pz + t[k] + lift * wn
                normals_out[i, k] = wn
            i += 1


def surface_points_numpy(
    word: np.ndarray,
    col_ray: np.ndarray,
    row_ray: np.ndarray,
    far: float,
    rot: np.ndarray,
    t: np.ndarray,
    normal_table: np.ndarray,
    lift: float,
    points_out: np.ndarray,
    normals_out: np.ndarray,
) -> None:
    """NumPy twin of :func:`surface_points`."""
    code = ((word >> 8) & 0xFF00) | (word >> 24)
    rows, cols = np.nonzero(code != 0xFFFF)
    texel = word[rows, cols]
    d = code[rows, cols].astype(np.float64) / 65535.0 * far / far
    p = (col_ray[cols] * d, row_ray[rows] * d, -far * d)
    n = normal_table[texel & 0xFFFF].T
    for k in range(3):
        normals_out[:, k] = rot[k, 0] * n[0] + rot[k, 1] * n[1] + rot[k, 2] * n[2]
        points_out[:, k] = rot[k, 0] * p[0] + rot[k, 1] * p[1] + rot[k, 2] * p[2] + t[k] + lift * normals_out[:, k]


@numba.njit(nogil=True, cache=True)
def depth_points(
    word: np.ndarray,
    depth: np.ndarray,
    normal_code: np.ndarray,
    col_ray: np.ndarray,
    row_ray: np.ndarray,
    orthographic: bool,
    rot: np.ndarray,
    t: np.ndarray,
    backstep: float,
    lift: float,
    points_out: np.ndarray,
    normals_out: np.ndarray,
) -> None:  # pragma: no cover - compiled; depth_points_numpy is its twin
    """World points and unit normals (M,3) float64 of the surface texels of ``word`` (the packed G-buffer as
    surface_points reads it: depth code B << 8 | A, 65535 = background), in row-major order, from the
    rasteriser's float view depth ``depth`` (H,W) (world units along -z) and camera-space normal
    ``normal_code`` (H,W) uint32 (packing.oct_decode16, the same float64 steps): the pixel centre's ray at
    that depth, stepped back ``backstep`` along the ray, then ``lift`` along the normal. col_ray, row_ray:
    the camera-space ray's x per column and y per row at z = -1 (camera.pixel_rays_camera); orthographic rays
    leave the pixel's point on the camera plane along -z; rot, t: camera-to-world."""
    h, w = word.shape
    i = 0
    for r in range(h):
        for c in range(w):
            texel = word[r, c]
            if ((texel >> 8) & 0xFF00) | (texel >> 24) == 0xFFFF:
                continue
            d = np.float64(depth[r, c])
            if orthographic:
                px, py, pz = col_ray[c], row_ray[r], -d + backstep
            else:
                px, py, pz = col_ray[c] * d, row_ray[r] * d, -d
                scale = 1.0 - backstep / np.sqrt(px * px + py * py + pz * pz)
                px, py, pz = px * scale, py * scale, pz * scale
            code = normal_code[r, c]
            nx = np.float64(code & 0xFFFF) / 65535.0 * 2.0 - 1.0
            ny = np.float64(code >> 16) / 65535.0 * 2.0 - 1.0
            nz = 1.0 - abs(nx) - abs(ny)
            fold = max(-nz, 0.0)
            nx = nx - fold if nx >= 0.0 else nx + fold
            ny = ny - fold if ny >= 0.0 else ny + fold
            length = np.sqrt(nx * nx + ny * ny + nz * nz)
            nx, ny, nz = nx / length, ny / length, nz / length
            for k in range(3):
                wn = rot[k, 0] * nx + rot[k, 1] * ny + rot[k, 2] * nz
                points_out[i, k] = rot[k, 0] * px + rot[k, 1] * py + rot[k, 2] * pz + t[k] + lift * wn
                normals_out[i, k] = wn
            i += 1


def depth_points_numpy(
    word: np.ndarray,
    depth: np.ndarray,
    normal_code: np.ndarray,
    col_ray: np.ndarray,
    row_ray: np.ndarray,
    orthographic: bool,
    rot: np.ndarray,
    t: np.ndarray,
    backstep: float,
    lift: float,
    points_out: np.ndarray,
    normals_out: np.ndarray,
) -> None:
    """NumPy twin of :func:`depth_points`, the same float64 operations in the same order."""
    code = ((word >> 8) & 0xFF00) | (word >> 24)
    rows, cols = np.nonzero(code != 0xFFFF)
    d = depth[rows, cols].astype(np.float64)
    if orthographic:
        p = (col_ray[cols], row_ray[rows], -d + backstep)
    else:
        p = (col_ray[cols] * d, row_ray[rows] * d, -d)
        scale = 1.0 - backstep / np.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
        p = (p[0] * scale, p[1] * scale, p[2] * scale)
    n = packing.oct_decode16(normal_code[rows, cols]).T
    for k in range(3):
        normals_out[:, k] = rot[k, 0] * n[0] + rot[k, 1] * n[1] + rot[k, 2] * n[2]
        points_out[:, k] = rot[k, 0] * p[0] + rot[k, 1] * p[1] + rot[k, 2] * p[2] + t[k] + lift * normals_out[:, k]


def warm_up() -> None:
    """Compile (or load from Numba's on-disk cache) every kernel for the types the tracer passes, so that a
    worker pays it at start, not in its first request."""
    f1, f3 = np.zeros(1, _F32), np.zeros((1, 3), _F32)
    unit = np.array([[0.0], [0.0], [1.0]])
    no_index = np.zeros(0, np.int64)
    occlusion_rays(np.zeros((1, 3)), unit, 1e-6, f1, f1, f1, f1, f1, f1, 0, 1, no_index, f3.copy(), f3.copy())
    point_randoms(np.zeros(1, np.int64), _U64(1), 0, 1, f1.copy(), f1.copy())
    screen_randoms(np.zeros(1, np.int64), 1, 0.5, 0.5, (0.0, 0.0), 0, 1, f1.copy(), f1.copy())
    open_fraction(np.zeros(1, np.int32), 1, f1.copy(), 0)
    unit_rows(np.zeros((1, 3)), np.ones((1, 3)), 0, 1, np.zeros((3, 1)))
    window_need(np.ones((1, 1), np.bool_), f1, 3, np.zeros(1, np.int64))
    one, p3 = np.zeros(1), np.zeros((1, 3))
    word = np.zeros((1, 1), np.uint32)
    surface_points(word, one, one, 1.0, np.eye(3), np.zeros(3), np.zeros((1, 3)), 0.0, p3, p3.copy())
    depth = np.ones((1, 1), _F32)
    for ortho in (False, True):
        depth_points(word, depth, word, one, one, ortho, np.eye(3), np.zeros(3), 0.0, 0.0, p3, p3.copy())
