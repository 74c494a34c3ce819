"""NumPy twin of shaders/packing.glsl: the packed RGBA8 G-buffer and position reconstruction.

Texel layout (one RGBA8 target, 4 bytes a pixel):
  R, G  camera-space normal x, y as n*0.5+0.5, 8 bits each; z is rebuilt as +sqrt(1-x²-y²) (faces the camera)
  B, A  linear view depth / far quantised to 16 bits, high byte in B, low byte in A
Background is (128, 128, 255, 255): depth code 65535, which no surface is given.

Normal encodings (request option ``normal_encoding``): ``camera`` (above, the default) or ``view``: R, G hold
x, y of the normal in a per-pixel frame whose z axis points from the surface to the eye along the pixel's
ray (:func:`view_frame`), so normals with camera-space z < 0, which perspective makes visible near the
image edges, survive; the decoded normal is rotated back to camera space (normal.png stays camera space).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from service.scene.camera import Camera

DEPTH_LEVELS = 65535
NORMAL_ENCODINGS = ("camera", "view")
BACKGROUND_CODE = 65535  # the clear value; surfaces quantise to at most 65534
BACKGROUND_TEXEL = np.array([128, 128, 255, 255], dtype=np.uint8)


def depth_code(depth: np.ndarray, far: float) -> np.ndarray:
    v = np.asarray(depth, dtype=np.float64) / far
    return np.clip(np.floor(v * DEPTH_LEVELS + 0.5), 0, BACKGROUND_CODE - 1).astype(np.uint16)


def pack(normal: np.ndarray, depth: np.ndarray, far: float) -> np.ndarray:
    """(..., 3) camera-space unit normals and (...) view depths -> (..., 4) uint8 texels."""
    n = np.asarray(normal, dtype=np.float64)
    rg = np.clip(np.floor((n[..., :2] * 0.5 + 0.5) * 255 + 0.5), 0, 255).astype(np.uint8)
    code = depth_code(depth, far)
    out = np.empty((*code.shape, 4), dtype=np.uint8)
    out[..., :2] = rg
    out[..., 2] = code >> 8
    out[..., 3] = code & 0xFF
    return out


def unpack_code(texels: np.ndarray) -> np.ndarray:
    t = np.asarray(texels)
    return t[..., 2].astype(np.uint16) << 8 | t[..., 3].astype(np.uint16)


def nearest_code(texels: np.ndarray) -> int:
    """The least depth code of a packed G-buffer's texels (..., 4): its nearest surface pixel, BACKGROUND_CODE
    on background alone. The depth bytes read as one big-endian word (0.2 ms at 512²)."""
    words = np.ascontiguousarray(texels, dtype=np.uint8).view(">u2")
    return int(words[..., 1].min()) if words.size else BACKGROUND_CODE


def unpack_mask(texels: np.ndarray) -> np.ndarray:
    """True where a surface was written."""
    return unpack_code(texels) != BACKGROUND_CODE


def unpack_depth(texels: np.ndarray, far: float) -> np.ndarray:
    """View depth (along -z) in world units; background pixels decode to ``far``."""
    return unpack_code(texels).astype(np.float64) / DEPTH_LEVELS * far


def guided(ao: np.ndarray, texels: np.ndarray, dtype: str = "nu2") -> np.ndarray:
    """The texel an AO pass writes when the denoiser follows (shaders/packing.glsl: guided_ao), for (H, W)
    AO in [0, 1] and the packed G-buffer: (AO, depth/far, the two normal bytes) as RGBA16 UNORM codes
    (uint16: the depth code itself, a byte b as 257 b) for ``dtype`` "nu2", or as float32 for "f4"."""
    t = np.asarray(texels)
    a = np.clip(np.asarray(ao, dtype=np.float64), 0.0, 1.0)
    if dtype == "nu2":
        out16 = np.empty((*a.shape, 4), dtype=np.uint16)
        out16[..., 0] = np.floor(a * 65535 + 0.5)
        out16[..., 1] = unpack_code(t)
        out16[..., 2:] = t[..., :2].astype(np.uint16) * 257
        return out16
    out = np.empty((*a.shape, 4), dtype=np.float32)
    out[..., 0] = a
    out[..., 1] = unpack_code(t) / DEPTH_LEVELS
    out[..., 2:] = t[..., :2] / 255
    return out


def unpack_normal(texels: np.ndarray) -> np.ndarray:
    t = np.asarray(texels)
    xy = t[..., :2].astype(np.float64) / 255 * 2 - 1
    z = np.sqrt(np.clip(1 - (xy**2).sum(axis=-1), 0, None))
    n = np.concatenate([xy, z[..., None]], axis=-1)
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def view_rays(width: int, height: int, scale: tuple[float, float], offset: tuple[float, float]) -> np.ndarray:
    """(H, W, 3) camera-space ray per pixel centre with z = -1, row 0 at the top (orthographic: the pixel's
    point at depth 1; its x, y hold at every depth)."""
    c = (np.arange(width) + 0.5) / width * 2 - 1
    r = 1 - (np.arange(height) + 0.5) / height * 2
    nx, ny = np.meshgrid(c, r)
    return np.stack([(nx - offset[0]) / scale[0], (ny - offset[1]) / scale[1], -np.ones_like(nx)], axis=-1)


def reconstruct_positions(
    texels: np.ndarray,
    far: float,
    scale: tuple[float, float],
    offset: tuple[float, float],
    orthographic: bool = False,
) -> np.ndarray:
    """(H, W, 3) camera-space positions from a packed G-buffer (row 0 at the top)."""
    depth01 = unpack_depth(texels, far) / far
    return positions_from_depth01(depth01, far, scale, offset, orthographic)


def positions_from_depth01(
    depth01: np.ndarray,
    far: float,
    scale: tuple[float, float],
    offset: tuple[float, float],
    orthographic: bool = False,
) -> np.ndarray:
    """(H, W, 3) camera-space positions of view depths given as depth/far (shaders/packing.glsl's
    texel_position, term for term). Perspective: the ray to the far plane times depth/far. Orthographic:
    parallel rays, so x, y are the pixel's own and only z follows the depth."""
    h, w = depth01.shape[:2]
    rays = view_rays(w, h, scale, offset)
    if orthographic:
        return np.concatenate([rays[..., :2], (-far * depth01)[..., None]], axis=-1)
    return rays * far * depth01[..., None]


def normal_image(texels: np.ndarray) -> np.ndarray:
    """RGBA uint8 normal image as served: rgb = rebuilt n*0.5+0.5, alpha 255 on surface, 0 on background."""
    return _served_normals(unpack_normal(texels), unpack_mask(texels))


def _served_normals(n: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Camera-space unit normals -> the served RGBA: n*0.5+0.5 in 8 bits, alpha 255 where ``mask``."""
    rgb = np.clip(np.floor((n * 0.5 + 0.5) * 255 + 0.5), 0, 255).astype(np.uint8)
    out = np.zeros((*mask.shape, 4), dtype=np.uint8)
    out[..., :3] = np.where(mask[..., None], rgb, 0)
    out[..., 3] = np.where(mask, 255, 0)
    return out


def depth_image(texels: np.ndarray) -> np.ndarray:
    """uint16 depth image as served: value/65535*far = view depth; background 65535."""
    return unpack_code(texels)


# -- view-ray-relative normal encoding (shaders/packing.glsl: pixel_to_eye, view_frame, pack_gbuffer_view,
# unpack_normal_view) -----------------------------------------------------------------------------------


def pixel_to_eye(
    width: int,
    height: int,
    scale: tuple[float, float],
    offset: tuple[float, float],
    orthographic: bool = False,
) -> np.ndarray:
    """(H, W, 3) unit camera-space vectors from the surface to the eye along each pixel's ray (row 0 at the
    top): the z axis of the view encoding's frame. Orthographic rays are parallel: +z everywhere, so the
    view encoding is the camera encoding there."""
    if orthographic:
        return np.broadcast_to(np.array([0.0, 0.0, 1.0]), (height, width, 3)).copy()
    rays = view_rays(width, height, scale, offset)
    return -rays / np.linalg.norm(rays, axis=-1, keepdims=True)


def view_frame(to_eye: np.ndarray) -> np.ndarray:
    """(..., 3, 3) orthonormal frames whose columns are t, b, r with r = ``to_eye`` (unit): the rotation taking
    camera z to r about z x r (Duff et al. 2017); at the image centre's ray (r = z) it is the identity."""
    r = np.asarray(to_eye, dtype=np.float64)
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    s = np.where(z >= 0.0, 1.0, -1.0)
    a = -1.0 / (s + z)
    b = x * y * a
    t = np.stack([1.0 + s * x * x * a, s * b, -s * x], axis=-1)
    bt = np.stack([b, s + y * y * a, -y], axis=-1)
    return np.stack([t, bt, r], axis=-1)


def noise_frame(normal: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(..., 3, 3) kernel frames (columns tangent, bitangent, n) of the methods that rotate a kernel about
    the normal (shaders/packing.glsl's noise_frame): the tangent at the angle of the noise vector ``r``
    (..., 2) in the fixed frame :func:`view_frame` builds about each unit normal."""
    n = np.asarray(normal, dtype=np.float64)
    f = view_frame(n)
    r = np.asarray(r, dtype=np.float64)
    t = r[..., :1] * f[..., 0] + r[..., 1:2] * f[..., 1]
    t = t / np.maximum(np.linalg.norm(t, axis=-1, keepdims=True), 1e-12)
    return np.stack([t, np.cross(n, t), n], axis=-1)


# The 8x8 super-tile of ssrt's 4x4 noise (packing.glsl: super_tile_share, tile_phase): where R spans
# SUPER_TILE_FROM texels the phases start to shift the noise apart, from SUPER_TILE_FULL by all of it.
SUPER_TILE_FROM, SUPER_TILE_FULL = 32.0, 64.0


def super_tile_share(
    positions: np.ndarray, scale: tuple[float, float], size: tuple[int, int], radius: float
) -> np.ndarray:
    """(...) share of the super-tile at camera-space ``positions`` (..., 3), perspective, for an image of
    ``size`` (W, H): 0 up to R projected over SUPER_TILE_FROM texels, 1 from SUPER_TILE_FULL."""
    return radius_share(positions, scale, size, radius, (SUPER_TILE_FROM, SUPER_TILE_FULL))


def edge_on_share(ns: np.ndarray, s: np.ndarray, delta: np.ndarray, edge: float) -> np.ndarray:
    """packing.glsl's edge_on_share (perspective): the share of its depth offset a neighbour keeps, 1 seen
    face-on or where p lies behind its plane (ns.delta >= 0), falling with |ns.v_s|² to ``edge`` seen edge-on.
    ``ns`` its unit normal, ``s`` its camera-space point, ``delta`` = s - p (..., 3)."""
    facing2 = (ns * s).sum(-1) ** 2 / np.maximum((s * s).sum(-1), 1e-30)
    return np.where((ns * delta).sum(-1) >= 0.0, 1.0, edge + (1.0 - edge) * facing2)


BEHIND_POINTS = 3  # packing.glsl: BEHIND_POINTS


def behind_span(
    h: np.ndarray, s: np.ndarray, radius: float, thick_r: float, thick_depth: float, orthographic: bool = False
) -> tuple[np.ndarray, float, float] | None:
    """packing.glsl's behind_span: the part of neighbour s's eye ray (s = p + h, camera space) past s that the
    horizon methods guess solid, from where it enters R about p to where it comes nearest p, cut at thick_r x
    radius and thick_depth of s's depth: (the ray's unit direction away from the eye, t_in, t_out), or None."""
    d = np.array([0.0, 0.0, -1.0]) if orthographic else s / np.linalg.norm(s)
    tc = -float(d @ h)
    if tc <= 0.0:
        return None
    dc2 = float(np.sum((h + tc * d) ** 2))
    if dc2 >= radius * radius:
        return None
    t_in = tc - float(np.sqrt(radius * radius - dc2))
    t_out = min(tc, thick_r * radius, thick_depth * -float(s[2]))
    return (d, t_in, t_out) if t_in < t_out else None


def behind_end_z(h: np.ndarray, s: np.ndarray, radius: float, thick_r: float, thick_depth: float) -> float:
    """packing.glsl's behind_end_z (perspective): the depth (camera z) where behind_span's solid would end, its
    t_out point's, without the span's square root; 1e30 where s's eye ray never comes within R of p."""
    d = s / np.linalg.norm(s)
    tc = -float(d @ h)
    if tc <= 0.0 or float(np.sum((h + tc * d) ** 2)) >= radius * radius:
        return 1e30
    return float(s[2]) + min(tc, thick_r * radius, thick_depth * -float(s[2])) * float(d[2])


def texels_per_unit(depth: np.ndarray | float, scale: tuple[float, float], size: tuple[int, int]) -> np.ndarray:
    """Texels a camera-space unit spans at view ``depth`` in an image of ``size`` (W, H), the mean of the two
    axes (packing.glsl's texels_per_unit, averaged as its users average it; orthographic: depth 1)."""
    return 0.25 * (scale[0] * size[0] + scale[1] * size[1]) / np.maximum(depth, 1e-30)


def radius_share(
    positions: np.ndarray, scale: tuple[float, float], size: tuple[int, int], radius: float, texels: tuple[float, float]
) -> np.ndarray:
    """(...) where R projected at camera-space ``positions`` (..., 3), perspective, in an image of ``size``
    (W, H) lies between ``texels`` (from, full): 0 up to the first, 1 from the second (packing.glsl's
    radius_share)."""
    ppu = texels_per_unit(-positions[..., 2], scale, size)
    return np.clip((radius * ppu - texels[0]) / (texels[1] - texels[0]), 0.0, 1.0)


def pack_view(normal: np.ndarray, depth: np.ndarray, far: float, to_eye: np.ndarray) -> np.ndarray:
    """:func:`pack` with the normal expressed in its pixel's view frame (``normal_encoding`` "view")."""
    local = np.einsum("...ji,...j->...i", view_frame(to_eye), np.asarray(normal, dtype=np.float64))
    return pack(local, depth, far)


def unpack_normal_view(texels: np.ndarray, to_eye: np.ndarray) -> np.ndarray:
    """Camera-space unit normals from view-encoded texels: the frame's z rebuilt >= 0, rotated back."""
    n = np.einsum("...ij,...j->...i", view_frame(to_eye), unpack_normal(texels))
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def unpack_normal_encoded(texels: np.ndarray, encoding: str, to_eye: np.ndarray | None = None) -> np.ndarray:
    """Camera-space unit normals under either encoding (``to_eye`` is needed for "view")."""
    if encoding == "camera":
        return unpack_normal(texels)
    if encoding == "view":
        if to_eye is None:
            raise ValueError("the view encoding needs each pixel's to_eye vector")
        return unpack_normal_view(texels, to_eye)
    raise ValueError(f"unknown normal encoding {encoding!r}: expected one of {', '.join(NORMAL_ENCODINGS)}")


def normal_image_view(texels: np.ndarray, to_eye: np.ndarray) -> np.ndarray:
    """:func:`normal_image` of a view-encoded G-buffer: the same camera-space rgb = n*0.5+0.5 (z may now be
    < 0, blue < 128), alpha 255 on the surface, 0 on background."""
    return _served_normals(unpack_normal_view(texels, to_eye), unpack_mask(texels))


def oct_encode16(n: np.ndarray) -> np.ndarray:
    """(..., 3) unit vectors -> (...,) uint32 codes: octahedral coordinates in 2 x 16 bits, x in the low half
    (shaders/gbuffer.frag: oct_encode16, in float32 as there)."""
    n = np.asarray(n, dtype=np.float32)
    n = n / (np.abs(n[..., 0]) + np.abs(n[..., 1]) + np.abs(n[..., 2]))[..., None]
    sign = np.where(n[..., :2] >= 0, np.float32(1), np.float32(-1))
    e = np.where((n[..., 2] < 0)[..., None], (1 - np.abs(n[..., [1, 0]])) * sign, n[..., :2])
    q = np.floor(np.clip(e * np.float32(0.5) + np.float32(0.5), 0, 1) * np.float32(65535) + np.float32(0.5))
    q = q.astype(np.uint32)
    return q[..., 0] | (q[..., 1] << 16)


def oct_decode16(code: np.ndarray) -> np.ndarray:
    """oct_encode16's codes -> (..., 3) float64 unit vectors (ray_kernels.depth_points decodes the same way)."""
    code = np.asarray(code, dtype=np.uint32)
    x = (code & 0xFFFF).astype(np.float64) / 65535.0 * 2.0 - 1.0
    y = (code >> 16).astype(np.float64) / 65535.0 * 2.0 - 1.0
    z = 1.0 - np.abs(x) - np.abs(y)
    fold = np.maximum(-z, 0.0)
    x = x + np.where(x >= 0.0, -fold, fold)
    y = y + np.where(y >= 0.0, -fold, fold)
    length = np.sqrt(x * x + y * y + z * z)
    return np.stack([x / length, y / length, z / length], axis=-1)


def world_positions(depth: np.ndarray, cam: Camera) -> np.ndarray:
    """(H, W, 3) float32 world-space positions of float view depths (0 = no surface: NaN there)."""
    p = positions_from_depth01(depth.astype(np.float64) / cam.far, cam.far, cam.scale, cam.offset, cam.orthographic)
    c2w = cam.camera_to_world
    world = p @ np.ascontiguousarray(c2w[:3, :3].T) + c2w[:3, 3]  # contiguous: see camera.fit_near_far
    world[depth <= 0] = np.nan
    return world.astype(np.float32)
