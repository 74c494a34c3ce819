"""The AO methods: what each needs from the pipeline, its quality presets and tuned defaults.

Every method estimates the same quantity (cosine-weighted obscurance within a radius R, 1 = open), reads
the same packed G-buffer, and is followed by the same depth-aware blur.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Method:
    name: str
    shader: str | None  # fragment shader of the AO pass; None for methods computed on the CPU
    presets: dict[str, int]  # quality name -> sample count
    default_preset: str
    params: dict[str, float] = field(default_factory=dict)  # tuned defaults, passed as u_<name> uniforms
    max_samples: int = 256
    description: str = ""

    @property
    def default_samples(self) -> int:
        return self.presets[self.default_preset]


def hammersley_cosine(n: int) -> np.ndarray:
    """(n, 3) cosine-distributed unit directions about +z from a Hammersley set (Malley's method)."""
    i = np.arange(n)
    u = (i + 0.5) / n
    bits = i.astype(np.uint32)
    bits = ((bits << 16) | (bits >> 16)) & 0xFFFFFFFF
    bits = ((bits & 0x55555555) << 1) | ((bits & 0xAAAAAAAA) >> 1)
    bits = ((bits & 0x33333333) << 2) | ((bits & 0xCCCCCCCC) >> 2)
    bits = ((bits & 0x0F0F0F0F) << 4) | ((bits & 0xF0F0F0F0) >> 4)
    bits = ((bits & 0x00FF00FF) << 8) | ((bits & 0xFF00FF00) >> 8)
    v = bits.astype(np.float64) / 2**32
    r = np.sqrt(u)
    phi = 2 * np.pi * v
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.clip(1 - u, 0, 1))], axis=1)


def hemisphere_kernel(n: int) -> np.ndarray:
    """Sample offsets (in units of R) for the hemisphere method: cosine-distributed directions, lengths
    crowded towards the centre as in the classic kernel (near occluders matter most)."""
    dirs = hammersley_cosine(n)
    # Lengths from a van der Corput sequence, independent of the direction order, then squared-lerped.
    k = np.arange(n)
    vdc = np.array([float(int(f"{x:032b}"[::-1], 2)) / 2**32 for x in k]) if n else np.zeros(0)
    scale = 0.1 + 0.9 * ((vdc + 0.5 / max(n, 1)) ** 2)
    return (dirs * scale[:, None]).astype(np.float32)


HEMISPHERE = Method(
    name="hemisphere",
    shader="ao_hemisphere.frag",
    presets={"low": 8, "medium": 16, "high": 32, "ultra": 64},
    default_preset="medium",
    params={"bias": 0.02},
    description="normal-oriented hemisphere kernel with a tiled rotation noise (Crytek/LearnOpenGL style)",
)

METHODS: dict[str, Method] = {m.name: m for m in (HEMISPHERE,)}


def noise_texture(size: int = 4, seed: int = 1234) -> np.ndarray:
    """(size, size, 2) uint8 rotation vectors in the tangent plane, fixed so images are deterministic."""
    rng = np.random.default_rng(seed)
    angles = rng.permutation(size * size) / (size * size) * 2 * np.pi + rng.uniform(0, 0.1)
    v = np.stack([np.cos(angles), np.sin(angles)], axis=1).reshape(size, size, 2)
    return np.clip(np.floor((v * 0.5 + 0.5) * 255 + 0.5), 0, 255).astype(np.uint8)
