"""NumPy twin of shaders/packing.glsl: the packed RGBA8 G-buffer and position reconstruction.

Texel layout (one RGBA8 target, 4 bytes a pixel):
  R, G  camera-space normal x, y as n*0.5+0.5, 8 bits each; z is rebuilt as +sqrt(1-x²-y²) (faces the camera)
  B, A  linear view depth / far quantised to 16 bits, high byte in B, low byte in A
Background is (128, 128, 255, 255): depth code 65535, which no surface is given.
"""

from __future__ import annotations

import numpy as np

DEPTH_LEVELS = 65535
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


def unpack_mask(texels: np.ndarray) -> np.ndarray:
    """True where a surface was written."""
    return unpack_code(texels) != BACKGROUND_CODE


def unpack_depth(texels: np.ndarray, far: float) -> np.ndarray:
    """View depth (along -z) in world units; background pixels decode to ``far``."""
    return unpack_code(texels).astype(np.float64) / DEPTH_LEVELS * far


def unpack_normal(texels: np.ndarray) -> np.ndarray:
    t = np.asarray(texels)
    xy = t[..., :2].astype(np.float64) / 255 * 2 - 1
    z = np.sqrt(np.clip(1 - (xy**2).sum(axis=-1), 0, None))
    n = np.concatenate([xy, z[..., None]], axis=-1)
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def view_rays(width: int, height: int, scale: tuple[float, float], offset: tuple[float, float]) -> np.ndarray:
    """(H, W, 3) camera-space ray per pixel centre with z = -1, row 0 at the top.

    The shader interpolates the same rays, scaled to the far plane, from the full-screen quad's corners;
    the function is linear in NDC so the interpolation is exact.
    """
    c = (np.arange(width) + 0.5) / width * 2 - 1
    r = 1 - (np.arange(height) + 0.5) / height * 2
    nx, ny = np.meshgrid(c, r)
    return np.stack([(nx - offset[0]) / scale[0], (ny - offset[1]) / scale[1], -np.ones_like(nx)], axis=-1)


def reconstruct_positions(
    texels: np.ndarray, far: float, scale: tuple[float, float], offset: tuple[float, float]
) -> np.ndarray:
    """(H, W, 3) camera-space positions from a packed G-buffer (row 0 at the top)."""
    h, w = texels.shape[:2]
    # ray to the far plane times depth/far: the shader's formulation, term for term.
    far_rays = view_rays(w, h, scale, offset) * far
    return far_rays * (unpack_depth(texels, far) / far)[..., None]


def normal_image(texels: np.ndarray) -> np.ndarray:
    """RGBA uint8 normal image as served: rgb = rebuilt n*0.5+0.5, alpha 255 on surface, 0 on background."""
    n = unpack_normal(texels)
    rgb = np.clip(np.floor((n * 0.5 + 0.5) * 255 + 0.5), 0, 255).astype(np.uint8)
    mask = unpack_mask(texels)
    out = np.zeros((*mask.shape, 4), dtype=np.uint8)
    out[..., :3] = np.where(mask[..., None], rgb, 0)
    out[..., 3] = np.where(mask, 255, 0)
    return out


def depth_image(texels: np.ndarray) -> np.ndarray:
    """uint16 depth image as served: value/65535*far = view depth; background 65535."""
    return unpack_code(texels)
