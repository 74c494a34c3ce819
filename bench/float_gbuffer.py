"""Benchmark-only variant of the pipeline with a float G-buffer (RGBA32F: normal x, y and depth/far as
32-bit floats, no 8- and 16-bit quantisation), to measure what the service's 4-byte packing costs in
accuracy and saves in time. Never used by the service.

The AO and blur shaders are the service's own, unchanged: they only see packing.glsl's functions, which this
variant replaces (the rest of packing.glsl, the geometric helpers, is kept as it is).
"""

from __future__ import annotations

import re

import numpy as np

from service.render import packing
from service.render.job import RenderJob
from service.render.pipeline import GBufferFormat
from service.render.shaders import read_shader

# Same layout as the packed texel, in floats: R, G = n.xy * 0.5 + 0.5, B = depth/far, A = 0 on a surface
# (the clear value leaves A = 1: background).
_FLOAT_FUNCTIONS = """
vec4 pack_gbuffer(vec3 n, float depth_over_far) { return vec4(n.xy * 0.5 + 0.5, depth_over_far, 0.0); }
float unpack_code(vec4 t) { return t.b * DEPTH_LEVELS; }
bool is_background(vec4 t) { return t.a > 0.5; }
float unpack_depth01(vec4 t) { return t.b; }
float depth_step_height(vec3 n, vec3 p, vec3 q, float far) { return 0.0; }  // no rounding to tolerate
vec3 unpack_normal(vec4 t) {
    vec2 xy = t.rg * 2.0 - 1.0;
    return normalize(vec3(xy, sqrt(max(0.0, 1.0 - dot(xy, xy)))));
}
"""
_REPLACED = ("pack_gbuffer", "unpack_code", "is_background", "unpack_depth01", "depth_step_height", "unpack_normal")


def float_packing_source() -> str:
    """packing.glsl with the packed codec's definitions renamed away and float ones put first, so every
    call (in the AO, blur and G-buffer shaders and in packing.glsl's own helpers) binds to the float codec."""
    src = read_shader("packing.glsl")
    names = "|".join(_REPLACED)
    renamed, count = re.subn(rf"^(\w+)\s+({names})\s*\(", r"\1 \2_rgba8(", src, flags=re.M)
    if count != len(_REPLACED):
        raise RuntimeError(f"packing.glsl changed: found {count} of the {len(_REPLACED)} codec functions")
    head, sep, rest = renamed.partition("const float DEPTH_LEVELS = 65535.0;")
    return head + sep + "\n" + _FLOAT_FUNCTIONS + rest


def _to_packed(texels: np.ndarray, job: RenderJob) -> np.ndarray:
    """Float texels -> the packed G-buffer (NumPy twin), so the benchmark scores it like the service's."""
    if job.normal_encoding != "camera":  # the repacking assumes camera-space normals
        raise ValueError("the float G-buffer variant supports normal_encoding 'camera' only")
    far = job.camera.far
    xy = texels[..., :2].astype(np.float64) * 2 - 1
    n = np.dstack([xy, np.sqrt(np.clip(1 - (xy**2).sum(-1), 0, None))])
    gbuf = packing.pack(n, texels[..., 2].astype(np.float64) * far, far)
    gbuf[texels[..., 3] > 0.5] = packing.BACKGROUND_TEXEL
    return gbuf


# RGBA32F G-buffer, the service's AO and blur shaders, the packed G-buffer back for scoring.
FLOAT_GBUFFER = GBufferFormat("rgba32f", dtype="f4", packing_source=float_packing_source, to_packed=_to_packed)
