"""The stability suite's hard cases (bench/stability/scenes.py), rendered small and held to bounds.

Each case measures every method against the ray-traced reference on the case's scene (bench/stability.py's
Runner, here at 80x80 pixels and 96 reference rays; references are cached on disk by bench/reference_cache.py
but a cold cache only costs time). A bound is the value measured on this implementation (llvmpipe; MEASURED
below) times 1.25 plus 0.01, so a regression breaks it and driver-level differences do not. Properties that
hold exactly are asserted exactly: scale invariance at power-of-two scales, determinism of every method
through the API, empty images. docs/stability.md has the full-size numbers and pictures.

To re-measure after a deliberate change: ``python -m tests.test_stability`` prints MEASURED afresh.
"""

from __future__ import annotations

import base64
import dataclasses
import json
from typing import Any

import numpy as np
import pytest
from scipy import ndimage

import service.render.raytrace as rt
from bench import stability as B
from bench.harness import eval_mask
from bench.scenes import find_mesh
from bench.stability import scenes as S
from bench.stability.creases import corner_window
from service.render import packing
from service.render.images import decode_png
from service.render.methods import METHODS
from service.scene import camera as cm
from tests.conftest import pixels

SIZE = 80
RAYS = 96
SCALE_SIZE = 96
NORMALS_SIZE = 128  # the pixels with n_z < 0 are thin bands at the balls' and pillars' edges


def bound(measured: float) -> float:
    return 1.25 * measured + 0.01


# The low-poly models: a generated icosphere always; Blender's Suzanne from ../shared/meshes when it is there.
FACET_MODELS = ("suzanne", "icosphere")
HAVE_SUZANNE = find_mesh("suzanne.obj") is not None


# Measured with `python -m tests.test_stability` (llvmpipe, 80x80, 96 rays): RMSE per case key and method.
# Re-measured after the kernel frame (packing.glsl noise_frame) and the denoiser's coarse schedule: where a
# row measured higher than before (the noise patterns moved: the hemisphere by up to 8%, ssrt on zero-normals
# by 20% at 80x80, better at 256x256 in docs/stability.md), the earlier, tighter value is kept.
# gtao's rows re-measured with its thin-occluder guess halved for surfaces seen edge-on (shaders/ao_gtao.frag:
# EDGE_FLOOR): every RMSE lower but the tall 8x2048 frame's (0.0903 before, 0.0902 with it; 0.0899 kept), and
# the temporal flicker lower than before it (1.473 -> 1.418; 1.26 kept).
# The hemisphere's rows likewise with its range check's depth offset halved edge-on (shaders/ao_hemisphere.frag:
# EDGE_DEPTH_SHARE), lower where lower; against the check in full two rose: cameras/fov170 with the view
# encoding 0.0875 -> 0.0989 and the temporal flicker 1.027 -> 1.1 (the earlier values kept).
# hbao's rows likewise with its attenuation's distance (shaders/ao_hbao.frag: weighed_distance), lower where
# lower; the temporal flicker 0.918 -> 0.96 (0.861 kept).
# hbao's and gtao's rows likewise with their slices drawn by their weight (packing.glsl: slice_angle), lower
# where lower (the depth clusters most: gtao at 10 units 0.074 -> 0.055, at 100 with far x10 0.107 -> 0.085);
# higher by at most 4% but gtao's grazing/10deg 0.0159 -> 0.0170 and bad/non-manifold 0.0806 -> 0.0833 (the
# earlier values kept).
# The three re-measured with the jitter paired with the rotations as Hammersley's set (methods.step_jitter),
# lower where lower; against the jitter before it, the rows' geometric mean 0.995 (the hemisphere), 1.001 (hbao),
# 0.995 (gtao), the most risen the hemisphere's temporal flicker 1.10 -> 1.15 and hbao's grazing/5deg 0.0153 ->
# 0.0163 (the earlier values kept).
# rtao's rows re-measured with its a-trous's step-1 extent across the view ray (filters.py: ATROUS): against
# the filter before it 40 of its 50 values lower, none higher (cameras/fov120 0.0190 -> 0.0145 the most), the
# temporal flicker 1.401 -> 1.328 (1.256, measured earlier, kept); and with its step-2 pass's share where its taps
# keep the surface, 26 more lower, none higher. With its pixels' screen pattern (ray_pattern.screen_randoms), rtao's
# and the default's (rtao at half resolution) rows against the hash before it: 68 lower, 16 higher (66 stored values
# lowered, the earlier values kept where higher), the most risen rtao's depth/1 0.0245 -> 0.0273 and the
# default's grazing/5deg 0.0060 -> 0.0067; the temporal flicker 1.326 -> 1.265 (rtao), 1.351 -> 1.216 (the default).
MEASURED: dict[str, dict[str, float]] = {
    "creases/corner": {
        "hemisphere": 0.0426,
        "hbao": 0.0461,
        "gtao": 0.0287,
        "ssrt": 0.0229,
        "rtao": 0.016,
        "default": 0.0196,
    },
    "creases/wall-behind": {
        "hemisphere": 0.0587,
        "hbao": 0.0556,
        "gtao": 0.0507,
        "ssrt": 0.0454,
        "rtao": 0.0107,
        "default": 0.0112,
    },
    "creases/wall-behind strip": {
        "hemisphere": 0.0762,
        "hbao": 0.0762,
        "gtao": 0.0762,
        "ssrt": 0.0762,
        "rtao": 0.0112,
        "default": 0.0106,
    },
    # the joints case (512² whatever SIZE: the leak along the notched corner's edges is under a texel at 80²)
    "joints/notched": {
        "hemisphere": 0.0463,
        "hbao": 0.0371,
        "gtao": 0.0315,
        "ssrt": 0.0099,
        "rtao": 0.0064,
        "default": 0.0071,
    },
    "joints/notched corner": {
        "hemisphere": 0.1069,
        "hbao": 0.1404,
        "gtao": 0.1354,
        "ssrt": 0.0408,
        "rtao": 0.0136,
        "default": 0.0158,
    },
    "joints/joined": {
        "hemisphere": 0.0464,
        "hbao": 0.0371,
        "gtao": 0.0315,
        "ssrt": 0.0098,
        "rtao": 0.0063,
        "default": 0.0071,
    },
    "joints/joined corner": {
        "hemisphere": 0.1069,
        "hbao": 0.1404,
        "gtao": 0.1354,
        "ssrt": 0.022,
        "rtao": 0.0142,
        "default": 0.0159,
    },
    "thin/fence": {
        "hemisphere": 0.0404,
        "hbao": 0.0433,
        "gtao": 0.044,
        "ssrt": 0.0272,
        "rtao": 0.0193,
        "default": 0.021,
    },
    "thin/gtao thickness": {"0": 0.1635, "0.5": 0.0449, "2": 0.0537},
    "discontinuity": {
        "hemisphere": 0.0341,
        "hbao": 0.0309,
        "gtao": 0.0273,
        "ssrt": 0.0178,
        "rtao": 0.0136,
        "default": 0.0202,
    },
    "discontinuity halo": {
        "hemisphere": 0.1379,
        "hbao": 0.1105,
        "gtao": 0.1317,
        "ssrt": 0.0333,
        "rtao": 0.0285,
        "default": 0.0832,
    },
    "grazing/5deg": {
        "hemisphere": 0.0174,
        "hbao": 0.0153,
        "gtao": 0.0056,
        "ssrt": 0.0092,
        "rtao": 0.005,
        "default": 0.006,
    },
    "grazing/5deg open min": {
        "hemisphere": 0.937,
        "hbao": 0.992,
        "gtao": 0.996,
        "ssrt": 1.0,
        "rtao": 1.0,
        "default": 1.0,
    },
    "grazing/10deg": {
        "hemisphere": 0.0184,
        "hbao": 0.0201,
        "gtao": 0.0159,
        "ssrt": 0.0114,
        "rtao": 0.0088,
        "default": 0.0138,
    },
    "grazing/10deg open min": {"hemisphere": 1.0, "hbao": 1.0, "gtao": 1.0, "ssrt": 1.0, "rtao": 1.0, "default": 1.0},
    "screen-edge/guard 0": {
        "hemisphere": 0.1231,
        "hbao": 0.0996,
        "gtao": 0.0981,
        "ssrt": 0.0313,
        "rtao": 0.0077,
        "default": 0.0094,
    },
    "screen-edge/guard 0 border": {
        "hemisphere": 0.1106,
        "hbao": 0.1113,
        "gtao": 0.0876,
        "ssrt": 0.0512,
        "rtao": 0.0099,
        "default": 0.0136,
    },
    "screen-edge/guard 0.25": {
        "hemisphere": 0.0427,
        "hbao": 0.0454,
        "gtao": 0.0272,
        "ssrt": 0.0188,
        "rtao": 0.0081,
        "default": 0.0098,
    },
    "screen-edge/guard 0.25 border": {
        "hemisphere": 0.0558,
        "hbao": 0.0789,
        "gtao": 0.0413,
        "ssrt": 0.0298,
        "rtao": 0.0104,
        "default": 0.0143,
    },
    "depth/0.1": {  # hbao and gtao re-measured with depth_step_height (before: 0.1388, 0.1402)
        "hemisphere": 0.1265,
        "hbao": 0.1103,
        "gtao": 0.1123,
        "ssrt": 0.1838,
        "rtao": 0.0222,
        "default": 0.0365,
    },
    "depth/0.1 far x10": {"hemisphere": 0.1423, "hbao": 0.112, "gtao": 0.2631, "ssrt": 0.1894},
    "depth/1": {
        "hemisphere": 0.0437,
        "hbao": 0.0511,
        "gtao": 0.0399,
        "ssrt": 0.0792,
        "rtao": 0.0245,
        "default": 0.0228,
    },
    "depth/1 far x10": {"hemisphere": 0.0686, "hbao": 0.0766, "gtao": 0.0741, "ssrt": 0.1589},
    "depth/10": {"hemisphere": 0.0498, "hbao": 0.063, "gtao": 0.0552, "ssrt": 0.0337, "rtao": 0.0239, "default": 0.055},
    "depth/10 far x10": {"hemisphere": 0.0498, "hbao": 0.0582, "gtao": 0.0507, "ssrt": 0.0554},
    "depth/100": {
        "hemisphere": 0.0611,
        "hbao": 0.0799,
        "gtao": 0.0847,
        "ssrt": 0.0302,
        "rtao": 0.0326,
        "default": 0.0594,
    },
    "depth/100 far x10": {"hemisphere": 0.0615, "hbao": 0.0806, "gtao": 0.0849, "ssrt": 0.0298},
    "depth/1000": {
        "hemisphere": 0.0701,
        "hbao": 0.0836,
        "gtao": 0.0797,
        "ssrt": 0.0387,
        "rtao": 0.0282,
        "default": 0.0624,
    },
    "depth/1000 far x10": {"hemisphere": 0.0701, "hbao": 0.0848, "gtao": 0.0796, "ssrt": 0.0387},
    "normals/fov90 camera": {
        "hemisphere": 0.0425,
        "hbao": 0.0715,
        "gtao": 0.039,
        "ssrt": 0.0216,
        "rtao": 0.0123,
        "default": 0.0135,
    },
    "normals/fov90 camera n_z<0": {"percent": 0.18, "max deg": 26.87, "rtao rmse": 0.0387},
    "normals/fov90 view": {
        "hemisphere": 0.0423,
        "hbao": 0.0709,
        "gtao": 0.0382,
        "ssrt": 0.0231,
        "rtao": 0.0123,
        "default": 0.0134,
    },
    "normals/fov90 view n_z<0": {"percent": 0.18, "max deg": 0.42, "rtao rmse": 0.0334},
    "normals/fov120 camera": {
        "hemisphere": 0.0203,
        "hbao": 0.0396,
        "gtao": 0.0269,
        "ssrt": 0.0162,
        "rtao": 0.0126,
        "default": 0.014,
    },
    "normals/fov120 camera n_z<0": {"percent": 0.09, "max deg": 6.98, "rtao rmse": 0.0142},
    "normals/fov120 view": {
        "hemisphere": 0.0199,
        "hbao": 0.0394,
        "gtao": 0.0266,
        "ssrt": 0.0159,
        "rtao": 0.0127,
        "default": 0.014,
    },
    "normals/fov120 view n_z<0": {"percent": 0.09, "max deg": 0.41, "rtao rmse": 0.0154},
    "faceting/suzanne flat": {
        "hemisphere": 0.0759,
        "hbao": 0.0533,
        "gtao": 0.0453,
        "ssrt": 0.039,
        "rtao": 0.0204,
        "default": 0.0335,
    },
    "faceting/suzanne smooth": {
        "hemisphere": 0.0842,
        "hbao": 0.0582,
        "gtao": 0.0524,
        "ssrt": 0.0401,
        "rtao": 0.021,
        "default": 0.0357,
    },
    "faceting/icosphere flat": {
        "hemisphere": 0.0485,
        "hbao": 0.0699,
        "gtao": 0.053,
        "ssrt": 0.012,
        "rtao": 0.0069,
        "default": 0.0081,
    },
    "faceting/icosphere smooth": {
        "hemisphere": 0.0493,
        "hbao": 0.0692,
        "gtao": 0.0539,
        "ssrt": 0.0123,
        "rtao": 0.0069,
        "default": 0.008,
    },
    "bad/degenerate": {
        "hemisphere": 0.0351,
        "hbao": 0.0482,
        "gtao": 0.0318,
        "ssrt": 0.0186,
        "rtao": 0.0135,
        "default": 0.0166,
    },
    "bad/duplicated": {
        "hemisphere": 0.0353,
        "hbao": 0.0482,
        "gtao": 0.0319,
        "ssrt": 0.0186,
        "rtao": 0.0135,
        "default": 0.0165,
    },
    "bad/inverted": {
        "hemisphere": 0.0351,
        "hbao": 0.0482,
        "gtao": 0.0318,
        "ssrt": 0.0186,
        "rtao": 0.0135,
        "default": 0.0166,
    },
    "bad/mixed-winding": {
        "hemisphere": 0.0353,
        "hbao": 0.0481,
        "gtao": 0.0319,
        "ssrt": 0.0186,
        "rtao": 0.0135,
        "default": 0.0166,
    },
    "bad/open": {
        "hemisphere": 0.0583,
        "hbao": 0.0648,
        "gtao": 0.0406,
        "ssrt": 0.0524,
        "rtao": 0.0172,
        "default": 0.0196,
    },
    "bad/non-manifold": {
        "hemisphere": 0.1321,
        "hbao": 0.1159,
        "gtao": 0.0806,
        "ssrt": 0.0781,
        "rtao": 0.0181,
        "default": 0.0221,
    },
    # Re-measured after intake computes all-zero file normals as if absent (crease angle), not patched.
    "bad/zero-normals": {
        "hemisphere": 0.0351,
        "hbao": 0.0482,
        "gtao": 0.0318,
        "ssrt": 0.0186,
        "rtao": 0.0135,
        "default": 0.0166,
    },
    "cameras/inside": {
        "hemisphere": 0.3835,
        "hbao": 0.3285,
        "gtao": 0.2743,
        "ssrt": 0.2416,
        "rtao": 0.0171,
        "default": 0.0184,
    },
    "cameras/near-cut": {
        "hemisphere": 0.0388,
        "hbao": 0.0408,
        "gtao": 0.0385,
        "ssrt": 0.0227,
        "rtao": 0.0179,
        "default": 0.0207,
    },
    "cameras/fov1": {
        "hemisphere": 0.0575,
        "hbao": 0.0688,
        "gtao": 0.0647,
        "ssrt": 0.0303,
        "rtao": 0.0219,
        "default": 0.0293,
    },
    "cameras/fov170": {
        "hemisphere": 0.0237,
        "hbao": 0.0337,
        "gtao": 0.1251,
        "ssrt": 0.2409,
        "rtao": 0.0091,
        "default": 0.0101,
    },
    "cameras/fov170 view": {
        "hemisphere": 0.0877,
        "hbao": 0.0325,
        "gtao": 0.1253,
        "ssrt": 0.2399,
        "rtao": 0.009,
        "default": 0.0102,
    },
    "cameras/wide-2048x8": {
        "hemisphere": 0.1315,
        "hbao": 0.1345,
        "gtao": 0.1346,
        "ssrt": 0.1359,
        "rtao": 0.0096,
        "default": 0.0105,
    },
    "cameras/tall-8x2048": {
        "hemisphere": 0.0976,
        "hbao": 0.0926,
        "gtao": 0.0892,
        "ssrt": 0.0141,
        "rtao": 0.0049,
        "default": 0.0051,
    },
    "temporal/flicker": {
        "hemisphere": 1.021,
        "hbao": 0.962,
        "gtao": 1.396,
        "ssrt": 1.576,
        "rtao": 1.256,
        "default": 1.216,
    },
}


def _rmse(scores: dict[str, dict[str, float]]) -> dict[str, float]:
    return {k: round(v["rmse"], 4) for k, v in scores.items()}


# -- measurements (shared by the tests and by the re-measuring entry point) ------------------------------


def measure_creases(r: B.Runner) -> dict[str, dict[str, float]]:
    case = S.creases()
    out = {}
    for shot in case.shots:
        _, pos = r.hits(case, r.camera(case, shot))
        sc = B.run_methods(r, case, shot, {"strip": pos[..., 0] < -2.0 + case.radius})
        out[f"creases/{shot.name}"] = _rmse({m: sc.scores[m] for m in B.METHOD_ORDER})
        if shot.name == "wall-behind":
            out["creases/wall-behind strip"] = _rmse({m: sc.scores[f"{m}/strip"] for m in B.METHOD_ORDER})
    return out


def measure_joints(r: B.Runner) -> dict[str, dict[str, float]]:
    case = S.joints()
    out = {}
    for shot in case.shots:
        _, pos = r.hits(case, r.camera(case, shot))
        sc = B.run_methods(r, case, shot, {"corner": corner_window(case, shot, pos)})
        out[f"joints/{shot.name}"] = _rmse({m: sc.scores[m] for m in B.METHOD_ORDER})
        out[f"joints/{shot.name} corner"] = _rmse({m: sc.scores[f"{m}/corner"] for m in B.METHOD_ORDER})
    return out


def measure_thin(r: B.Runner) -> dict[str, dict[str, float]]:
    case = S.thin()
    shot = case.shots[0]
    sc = B.run_methods(r, case, shot)
    out = {"thin/fence": _rmse({m: sc.scores[m] for m in B.METHOD_ORDER})}
    th = {}
    for t in (0.0, 0.5, 2.0):
        fr = r.shoot(case, shot, "gtao", params={"thickness": t})
        th[f"{t:g}"] = B.score(fr.ao, sc.ref["ao"], sc.mask)
    out["thin/gtao thickness"] = _rmse(th)
    return out


def measure_discontinuity(r: B.Runner) -> dict[str, dict[str, float]]:
    case = S.discontinuity()
    shot = case.shots[0]
    box = r.part_mask(case, r.camera(case, shot), "box")
    band = ndimage.binary_dilation(box, iterations=3) & ~box
    sc = B.run_methods(r, case, shot, {"halo": band})
    return {
        "discontinuity": _rmse({m: sc.scores[m] for m in B.METHOD_ORDER}),
        "discontinuity halo": _rmse({m: sc.scores[f"{m}/halo"] for m in B.METHOD_ORDER}),
    }


def measure_grazing(r: B.Runner) -> dict[str, dict[str, float]]:
    case = S.grazing()
    out = {}
    for shot in case.shots:
        open_plane, _ = B.grazing_regions(r, case, r.camera(case, shot))  # truth 1, away from the box's halo
        sc = B.run_methods(r, case, shot)
        out[f"grazing/{shot.name}"] = _rmse({m: sc.scores[m] for m in B.METHOD_ORDER})
        out[f"grazing/{shot.name} open min"] = {
            m: round(float(sc.frames[m].ao[sc.mask & open_plane].min()), 3) for m in B.METHOD_ORDER
        }
    return out


def measure_screen_edge(r: B.Runner) -> dict[str, dict[str, float]]:
    case = S.screen_edge()
    shot = case.shots[0]
    base = {m: r.shoot(case, shot, m) for m in B.METHOD_ORDER}
    cam = base["gtao"].camera
    ref = r.reference(case, cam)
    mask = eval_mask(base["gtao"].result.gbuffer, ref, cam)
    k = max(1, round(B.EDGE_STRIP * r.size))
    border = np.ones(mask.shape, dtype=bool)
    border[k:-k, k:-k] = False
    out = {}
    for gb in (0.0, 0.25):
        frames = base if gb == 0 else {m: r.shoot(case, shot, m, guard_band=gb) for m in B.METHOD_ORDER}
        out[f"screen-edge/guard {gb:g}"] = _rmse({m: B.score(f.ao, ref["ao"], mask) for m, f in frames.items()})
        out[f"screen-edge/guard {gb:g} border"] = _rmse(
            {m: B.score(f.ao, ref["ao"], mask & border) for m, f in frames.items()}
        )
    return out


def measure_depth(r: B.Runner) -> dict[str, dict[str, float]]:
    case = S.depth_precision()
    shot = case.shots[0]
    near = r.camera(case, shot, near=B.NEAR_FOR_DEPTH)
    coarse = r.camera(case, shot, near=B.NEAR_FOR_DEPTH, far=10 * near.far)
    out = {}
    for d in S.DEPTH_DISTANCES:
        radius = S.depth_radius(d)
        part = r.part_mask(case, near, f"{d:g}")
        ref = r.reference(case, near, radius)
        common = eval_mask(r.render(r.job(case, near, "gtao", radius=radius)).result.gbuffer, ref, near) & part
        out[f"depth/{d:g}"] = _rmse(
            {m: B.score(r.render(r.job(case, near, m, radius=radius)).ao, ref["ao"], common) for m in B.METHOD_ORDER}
        )
        out[f"depth/{d:g} far x10"] = _rmse(
            {m: B.score(r.render(r.job(case, coarse, m, radius=radius)).ao, ref["ao"], common) for m in B.GL_METHODS}
        )
    return out


def measure_normals(r: B.Runner) -> dict[str, dict[str, float]]:
    case = S.wide_normals()
    out = {}
    wide = B.Runner(r.pipeline, size=NORMALS_SIZE, rays=r.rays, use_cache=r.use_cache)  # n_z < 0: thin bands
    for shot in case.shots:
        r = wide
        cam = r.camera(case, shot)
        truth = r.true_normals(case, cam)
        ref = r.reference(case, cam)
        mask = None
        for enc in ("camera", "view"):
            frames = {m: r.shoot(case, shot, m, normal_encoding=enc) for m in B.METHOD_ORDER}
            if mask is None:
                mask = eval_mask(frames["gtao"].result.gbuffer, ref, cam)
            out[f"normals/{shot.name} {enc}"] = _rmse({m: B.score(f.ao, ref["ao"], mask) for m, f in frames.items()})
            res = frames["gtao"].result
            dec = packing.unpack_normal_encoded(res.gbuffer, enc, res.to_eye)
            behind = mask & (truth[..., 2] < 0)
            ang = B._angles(dec, truth, behind)
            out[f"normals/{shot.name} {enc} n_z<0"] = {
                "percent": round(float(100 * behind.sum() / mask.sum()), 2),
                "max deg": round(float(ang.max()), 2),
                "rtao rmse": round(B.score(frames["rtao"].ao, ref["ao"], behind)["rmse"], 4),
            }
    for model in FACET_MODELS:
        if model == "suzanne" and not HAVE_SUZANNE:
            continue  # extra coverage: test_low_poly_faceting skips it, saying why
        for normals in ("flat", "smooth"):
            c = S.faceting(model, normals)
            sc = B.run_methods(wide, c, c.shots[0])
            out[f"faceting/{model} {normals}"] = _rmse({m: sc.scores[m] for m in B.METHOD_ORDER})
    return out


def measure_bad_geometry(r: B.Runner) -> dict[str, dict[str, float]]:
    out = {}
    for kind in S.BAD_GEOMETRY:
        case = S.bad_geometry(kind)
        sc = B.run_methods(r, case, case.shots[0], outputs=("ao", "normal", "depth"))
        assert all(B.decoded_outputs_finite(f.result) for f in sc.frames.values()), kind
        out[f"bad/{kind}"] = _rmse({m: sc.scores[m] for m in B.METHOD_ORDER})
    return out


def measure_cameras(r: B.Runner) -> dict[str, dict[str, float]]:
    case = S.cameras()
    out = {}
    for shot in case.shots:
        if shot.name in S.EMPTY_SHOTS:
            continue
        frames = {m: r.shoot(case, shot, m, outputs=("ao", "normal", "depth")) for m in B.METHOD_ORDER}
        assert all(B.decoded_outputs_finite(f.result) for f in frames.values()), shot.name
        cam = frames["gtao"].camera
        ref = r.reference(case, cam)
        mask = eval_mask(frames["gtao"].result.gbuffer, ref, cam)
        out[f"cameras/{shot.name}"] = _rmse({m: B.score(f.ao, ref["ao"], mask) for m, f in frames.items()})
        if shot.name == "fov170":  # many normals with camera-space z < 0 here: the view encoding keeps them
            view = {m: r.shoot(case, shot, m, normal_encoding="view") for m in B.METHOD_ORDER}
            out["cameras/fov170 view"] = _rmse({m: B.score(f.ao, ref["ao"], mask) for m, f in view.items()})
    return out


def measure_temporal(r: B.Runner, frames_n: int = 6) -> dict[str, dict[str, float]]:
    case = S.orbit(frames_n)
    per: dict[str, list[np.ndarray]] = {m: [] for m in B.METHOD_ORDER}
    refs, masks = [], []
    for shot in case.shots:
        frames = {m: r.shoot(case, shot, m) for m in B.METHOD_ORDER}
        cam = frames["gtao"].camera
        ref = r.reference(case, cam)
        refs.append(ref["ao"].astype(np.float64))
        masks.append(eval_mask(frames["gtao"].result.gbuffer, ref, cam))
        for m in B.METHOD_ORDER:
            per[m].append(frames[m].ao)
    return {"temporal/flicker": {m: round(B.flicker(per[m], refs, masks)["ratio"], 3) for m in B.METHOD_ORDER}}


MEASURES = (
    measure_creases,
    measure_joints,
    measure_thin,
    measure_discontinuity,
    measure_grazing,
    measure_screen_edge,
    measure_depth,
    measure_normals,
    measure_bad_geometry,
    measure_cameras,
    measure_temporal,
)


# -- fixtures -------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def runner(pipeline) -> B.Runner:
    return B.Runner(pipeline, size=SIZE, rays=RAYS)


@pytest.fixture(scope="module")
def measured(runner) -> dict[str, dict[str, float]]:
    """Every case measured once for the module (the tests below check their part of it)."""
    out: dict[str, dict[str, float]] = {}
    for fn in MEASURES:
        out.update(fn(runner))
    return out


def _check_rmse(measured: dict, key: str) -> None:
    for m, v in measured[key].items():
        assert v == v, (key, m, "no pixels scored")
        assert v <= bound(MEASURED[key][m]), (key, m, v, MEASURED[key][m])


# -- the cases ------------------------------------------------------------------------------------------


def test_creases_and_corners(measured) -> None:
    for key in ("creases/corner", "creases/wall-behind", "creases/wall-behind strip"):
        _check_rmse(measured, key)
    # the floor strip whose occluder stands behind the camera: only the ray tracer sees it
    strip = measured["creases/wall-behind strip"]
    assert strip["rtao"] < 0.25 * min(strip[m] for m in B.GL_METHODS)


def test_walls_meeting_edge_to_edge(measured) -> None:
    for key in ("joints/notched", "joints/notched corner", "joints/joined", "joints/joined corner"):
        _check_rmse(measured, key)
    # the two corners differ only behind their visible faces: the one-layer methods read the same G-buffer
    for m in ("hemisphere", "hbao", "gtao"):
        for where in ("", " corner"):
            assert measured[f"joints/notched{where}"][m] == pytest.approx(
                measured[f"joints/joined{where}"][m], abs=2e-3
            )


def test_thin_occluders_and_the_thickness_mitigation(measured) -> None:
    _check_rmse(measured, "thin/fence")
    _check_rmse(measured, "thin/gtao thickness")
    th = measured["thin/gtao thickness"]
    assert th["0"] > 2.5 * th["0.5"]  # without the compensation the wall behind the fence goes dark


@pytest.mark.parametrize("method", ["hbao", "gtao"])
def test_the_solid_guessed_behind_a_slat_holds_only_where_the_next_sample_agrees(pipeline, method, monkeypatch) -> None:
    """hbao and gtao guess a solid behind a sample beyond R (shaders/packing.glsl: behind_span) and keep the guess
    only if the march's next sample is no deeper than where that solid ends (BEHIND_NEXT): behind a slat it is
    the wall far behind, so the slat stays thin. Measured on the fence at 256² (RMSE, always / as shipped /
    no guess): hbao 0.0697 / 0.0629 / 0.0509, gtao 0.0659 / 0.0567 / 0.0544."""
    always = dataclasses.replace(METHODS[method], name=f"{method}-always-behind", defines=(("BEHIND_NEXT", 0),))
    monkeypatch.setitem(METHODS, always.name, always)
    r = B.Runner(pipeline, size=256, rays=RAYS)
    case = S.thin()
    cam = r.camera(case, case.shots[0])
    ref = r.reference(case, cam)
    rmse = {}
    for m in (method, always.name):
        fr = r.render(r.job(case, cam, m))
        rmse[m] = B.score(fr.ao, ref["ao"], eval_mask(fr.result.gbuffer, ref, cam))["rmse"]
    assert rmse[method] < 0.93 * rmse[always.name], rmse


def test_depth_discontinuity_halos(measured) -> None:
    _check_rmse(measured, "discontinuity")
    _check_rmse(measured, "discontinuity halo")


def test_grazing_angles(measured) -> None:
    for deg in ("5deg", "10deg"):
        _check_rmse(measured, f"grazing/{deg}")
        low = measured[f"grazing/{deg} open min"]
        for m in B.METHOD_ORDER:  # the open plane (truth 1) stays open: no acne
            assert low[m] >= MEASURED[f"grazing/{deg} open min"][m] - 0.05, (deg, m, low[m])


def test_screen_edges_and_the_guard_band(measured) -> None:
    for key in ("guard 0", "guard 0 border", "guard 0.25", "guard 0.25 border"):
        _check_rmse(measured, f"screen-edge/{key}")
    before, after = measured["screen-edge/guard 0 border"], measured["screen-edge/guard 0.25 border"]
    for m in B.GL_METHODS:
        assert after[m] < 0.8 * before[m], (m, before[m], after[m])  # the guard band helps every one


def test_depth_precision(measured, runner) -> None:
    for d in S.DEPTH_DISTANCES:
        _check_rmse(measured, f"depth/{d:g}")
        _check_rmse(measured, f"depth/{d:g} far x10")
    # Where the depth step far/65535 reaches R (the cluster at 1 under far x 10), precision shows.
    assert measured["depth/1 far x10"]["gtao"] > measured["depth/1"]["gtao"] + 0.005
    # Where the step is a sizeable part of R (0.6 R at 1, 6 R at 0.1) the blur runs its coarse schedule
    # (service/render/denoise.py): the one-layer methods are back at the relative-depth blur's RMSE of
    # docs/stability.md at 309f744 (hemisphere 0.051 / 0.130, gtao 0.070 / 0.139) within its 5% "same".
    # With the surface-aware schedule there they measured 0.058 / 0.168 and 0.080 / 0.163.
    for d, before in ((1.0, {"hemisphere": 0.0509, "gtao": 0.0700}), (0.1, {"hemisphere": 0.1296, "gtao": 0.1389})):
        for m, v in before.items():
            assert measured[f"depth/{d:g}"][m] <= 1.05 * v + 0.001, (d, m, measured[f"depth/{d:g}"][m], v)
    # hbao and gtao take no neighbour within the 16-bit depth's rounding of the tangent plane as an occluder
    # (shaders/packing.glsl: depth_step_height): on the nearest cluster, steps about 6 R, they score below the
    # hemisphere (measured hbao 0.111, gtao 0.112, the hemisphere 0.132; counting them, 0.139 and 0.140).
    for m in ("hbao", "gtao"):
        assert measured["depth/0.1"][m] < 0.93 * measured["depth/0.1"]["hemisphere"], measured["depth/0.1"]
    # The fitted near (floored at far/10^4) clips the nearest cluster; an explicit near draws it.
    case = S.depth_precision()
    part = runner.part_mask(case, runner.camera(case, case.shots[0]), "0.1")
    fitted = runner.shoot(case, case.shots[0], "gtao").result.gbuffer
    explicit = runner.render(runner.job(case, runner.camera(case, case.shots[0], near=0.05), "gtao")).result.gbuffer
    assert packing.unpack_mask(fitted)[part].mean() < 0.1
    assert packing.unpack_mask(explicit)[part].mean() > 0.9


def test_wide_fov_normals_and_the_view_encoding(measured) -> None:
    for fov in ("fov90", "fov120"):
        for enc in ("camera", "view"):
            _check_rmse(measured, f"normals/{fov} {enc}")
        cam_nz, view_nz = measured[f"normals/{fov} camera n_z<0"], measured[f"normals/{fov} view n_z<0"]
        assert cam_nz["percent"] > 0.05  # the case provokes it (in thin bands: 0.1-0.2% of the pixels)
        assert cam_nz["max deg"] > 5.0  # the camera encoding mirrors those normals (measured 7-27 degrees)
        assert view_nz["max deg"] < 1.5  # the view encoding keeps them (measured 0.4)
        # rtao leaves along the rasterised triangle's own normal (cpu_methods.raster_points), so the
        # encoding reaches it only through the denoiser's guide: never worse with the view encoding
        assert view_nz["rtao rmse"] <= cam_nz["rtao rmse"] + 0.002


@pytest.mark.parametrize("model", FACET_MODELS)
def test_low_poly_faceting(measured, model: str) -> None:
    if model == "suzanne" and not HAVE_SUZANNE:
        pytest.skip("extra coverage: suzanne.obj is in ../shared/meshes, not beside this checkout")
    for normals in ("flat", "smooth"):
        _check_rmse(measured, f"faceting/{model} {normals}")


@pytest.mark.parametrize("kind", S.BAD_GEOMETRY)
def test_bad_geometry_that_is_still_a_mesh(measured, kind: str) -> None:
    _check_rmse(measured, f"bad/{kind}")  # (and no NaN or infinity: measure_bad_geometry asserts it)


def test_bad_geometry_through_the_api(client) -> None:
    cam = {"eye": [1.6, 1.3, 1.9], "target": [0.0, 0.3, -0.2]}
    for kind in S.BAD_GEOMETRY:
        params = {"camera": cam, "width": 48, "height": 40, "method": "gtao"}
        r = client.post(
            "/v1/render",
            files={"mesh": (f"{kind}.obj", S.bad_obj(kind))},
            data={"params": json.dumps(params)},
        )
        assert r.status_code == 200, (kind, r.text)
        _check_images(r.json(), 48, 40)


def test_cameras(measured) -> None:
    for shot in S.cameras().shots:
        if shot.name not in S.EMPTY_SHOTS:
            _check_rmse(measured, f"cameras/{shot.name}")
    _check_rmse(measured, "cameras/fov170 view")
    # at fov 170 the camera packing mirrors many normals; rtao, which casts about the rasterised triangle's
    # own normal, no longer depends on it (it did: 0.0598 with the camera encoding, 0.0154 with the view one)
    assert measured["cameras/fov170"]["rtao"] < 0.02 and measured["cameras/fov170 view"]["rtao"] < 0.02


def _check_images(body: dict[str, Any], width: int, height: int) -> dict[str, np.ndarray]:
    """Decode a /v1/render answer: sizes, consistency of the three images, finite metadata."""
    imgs = {k: decode_png(base64.b64decode(v)) for k, v in body["images"].items()}
    meta = body["meta"]
    for key in ("near", "far", "radius"):
        assert np.isfinite(meta[key]), key
    assert all(np.isfinite(v) for v in meta["timings_ms"].values())
    ao, nrm, depth = imgs["ao"], imgs["normal"], imgs["depth"]
    assert ao.shape == (height, width) and nrm.shape == (height, width, 4) and depth.shape == (height, width)
    bg = depth == 65535
    assert np.all(ao[bg] == 255) and np.all(nrm[..., 3][bg] == 0) and np.all(nrm[..., 3][~bg] == 255)
    n = nrm[..., :3].astype(np.float64)[~bg] / 255 * 2 - 1
    assert np.all(np.abs(np.linalg.norm(n, axis=-1) - 1) < 0.02)  # unit normals: nothing NaN-born
    return imgs


@pytest.mark.parametrize("shot", S.EMPTY_SHOTS)
@pytest.mark.parametrize("method", ["hemisphere", "hbao", "gtao", "rtao", "reference"])
def test_empty_views_are_empty_images_not_errors(client, shot: str, method: str) -> None:
    s = S.cameras().shot(shot)
    params = {
        "sample": "still-life",
        "camera": {"eye": list(s.camera.eye), "target": list(s.camera.target), "fov_y_deg": s.camera.fov_y_deg},
        "width": 40,
        "height": 24,
        "method": method,
        "guard_band": 0.1,
    }
    r = client.post("/v1/render", data={"params": json.dumps(params)})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["meta"]["visible"] is False
    imgs = _check_images(body, 40, 24)
    assert np.all(imgs["ao"] == 255) and np.all(imgs["depth"] == 65535) and np.all(imgs["normal"] == 0)


@pytest.mark.parametrize("size", [(2048, 8), (8, 2048), (1, 1)])
def test_extreme_aspect_ratios_through_the_api(client, size: tuple[int, int]) -> None:
    s = still_life_shot()
    w, h = size
    params = {
        "sample": "still-life",
        "camera": {"eye": list(s.camera.eye), "target": list(s.camera.target), "fov_y_deg": 1.0 if w > h else 90.0},
        "width": w,
        "height": h,
        "method": "gtao",
    }
    r = client.post("/v1/render", data={"params": json.dumps(params)})
    assert r.status_code == 200, r.text
    _check_images(r.json(), w, h)


def still_life_shot() -> S.Shot:
    """The still-life sample's own camera (the cameras case's near-cut shot, less its near plane)."""
    return S.cameras().shot("near-cut")


def test_temporal_flicker(measured) -> None:
    flick = measured["temporal/flicker"]
    for m in B.METHOD_ORDER:
        assert flick[m] <= bound(MEASURED["temporal/flicker"][m]), (m, flick[m])


@pytest.mark.parametrize("method", ["hemisphere", "hbao", "gtao", "rtao", "reference", "auto"])
def test_same_request_gives_byte_identical_images(client, method: str) -> None:
    """The noise is fixed to the screen and every method deterministic: the same view asked for four times
    in a batch (fed one view per worker, so both worker processes of this client's pool render it) and
    again in a second request gives the same bytes in every image."""
    s = still_life_shot()
    cam = {"eye": list(s.camera.eye), "target": list(s.camera.target), "fov_y_deg": s.camera.fov_y_deg}
    params: dict[str, Any] = {"sample": "still-life", "cameras": [cam] * 4, "width": 56, "height": 48}
    params["method"] = method
    if method == "reference":
        params["samples"] = 32
    results = []
    for _ in range(2):
        r = client.post("/v1/render", data={"params": json.dumps(params)})
        assert r.status_code == 200, r.text
        results += r.json()["results"]
    assert len({res["meta"]["worker"] for res in results}) == 2  # both processes took part
    for res in results[1:]:
        assert pixels(res["images"]) == pixels(results[0]["images"]), method


# -- scale ----------------------------------------------------------------------------------------------


def _scaled(runner_: B.Runner, scale: float, method: str) -> Any:
    c = S.scaled_still_life(scale)
    kw = {"samples": 32} if method == "reference" else {}
    return runner_.shoot(c, c.shots[0], method, outputs=("ao", "normal", "depth"), **kw).result


@pytest.mark.parametrize("method", ["hemisphere", "hbao", "gtao", "rtao", "reference"])
def test_scale_invariance(pipeline, method: str) -> None:
    """The still-life at 2^-10 and 2^13 times its size (camera and radius scaled with it) gives the very
    same bytes in every output: multiplying by a power of two only shifts exponents, so every float
    operation of the pipeline (float64 camera fitting, float32 GL, Embree's float32 traversal) rounds
    exactly as at scale 1. At 1e-3 and 1e4 the vertices themselves round differently in float32 (relative
    6e-8), so exact equality cannot be promised: a texel's depth code can move by one step, a pixel centre
    on a triangle edge or a ray grazing one can flip. Measured here (96x96): identical AO bytes, G-buffer
    bytes different on 0.15-0.22% of the texels (depth codes, by one); at 256x256 (docs/stability.md) AO
    within one code on at most 0.02% of the pixels, the reference's on one pixel. Bound: AO bytes differ on
    at most 0.2% of the pixels (by at most one code but for the reference, whose primary hit may change),
    G-buffer bytes on at most 0.5% of the texels, depth codes by at most one."""
    r = B.Runner(pipeline, size=SCALE_SIZE)
    base = _scaled(r, 1.0, method)
    for s in (2.0**-10, 2.0**13):
        res = _scaled(r, s, method)
        assert np.array_equal(res.ao, base.ao), s
        assert np.array_equal(res.gbuffer, base.gbuffer), s  # normal.png and depth.png are decoded from it
    for s in (1e-3, 1e4):
        res = _scaled(r, s, method)
        d = np.abs(res.ao.astype(int) - base.ao.astype(int))
        g = np.any(res.gbuffer != base.gbuffer, axis=-1)
        code = np.abs(packing.unpack_code(res.gbuffer).astype(int) - packing.unpack_code(base.gbuffer).astype(int))
        assert np.mean(d > 0) <= 0.002, (s, np.mean(d > 0))
        if method != "reference":
            assert d.max() <= 1, (s, d.max())
        assert g.mean() <= 0.005 and code[packing.unpack_mask(base.gbuffer)].max() <= 1, (s, g.mean())


def test_scale_invariance_through_the_api_with_the_default_radius(client) -> None:
    """Uploaded at three scales with no radius given: the default radius (a tenth of the bounding box's
    diagonal) scales with the mesh, and the AO, normal and depth images are the same bytes."""
    case = S.scaled_still_life(1.0)
    v, f = case.geometry.vertices.astype(np.float64), case.geometry.faces
    shot = case.shots[0]
    images = []
    for s in (1.0, 2.0**-10, 2.0**13):
        lines = [f"v {float(x) * s!r} {float(y) * s!r} {float(z) * s!r}" for x, y, z in v]
        obj = "\n".join([*lines, *(f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f)])
        cam = {
            "eye": [x * s for x in shot.camera.eye],
            "target": [x * s for x in shot.camera.target],
            "fov_y_deg": shot.camera.fov_y_deg,
        }
        params = {"camera": cam, "width": 48, "height": 48, "method": "gtao", "normals": "smooth"}
        r = client.post("/v1/render", files={"mesh": ("s.obj", obj.encode())}, data={"params": json.dumps(params)})
        assert r.status_code == 200, r.text
        images.append(pixels(r.json()["images"]))
    assert images[1] == images[0] and images[2] == images[0]


# -- the reference's concave edges ----------------------------------------------------------------------


def test_reference_has_no_black_lines_on_the_cornell_box_edges(runner, monkeypatch: pytest.MonkeyPatch) -> None:
    """The symmetric cornell-box view puts pixel centres exactly on the room's edges (the image
    diagonals); the reference gave them AO 0. Its origin now steps back towards the camera
    (service/render/raytrace.py, BACKSTEP); without the step the lines come back, so this test sees them."""
    from service.scene.samples import get_sample

    s = get_sample("cornell-box")
    w = 64
    cam = cm.build_camera(
        cm.look_at(s.eye, s.target, (0, 1, 0)),
        w,
        w,
        cm.intrinsics_from_fov(s.fov_y_deg, w, w),
        s.geometry.vertices,
        s.geometry.faces,
    )
    o, d = cm.pixel_rays_world(cam)
    tracer = rt.Tracer(s.geometry.vertices, s.geometry.faces)
    ao = rt.reference_ao(tracer, o, d, s.radius, 64)["ao"]
    assert ao.min() > 0.2  # measured 0.27: the darkest pixels are the room's corners
    monkeypatch.setattr(rt, "BACKSTEP", 0.0)
    assert (rt.reference_ao(tracer, o, d, s.radius, 64)["ao"] < 0.1).sum() > 20  # measured 48


if __name__ == "__main__":  # re-measure: prints MEASURED for this file
    from service.render.renderer import open_renderer

    p = open_renderer()
    r = B.Runner(p, size=SIZE, rays=RAYS)
    values: dict[str, dict[str, float]] = {}
    for fn in MEASURES:
        values.update(fn(r))
    print("MEASURED: dict[str, dict[str, float]] = {")
    for k, v in values.items():
        print(f"    {k!r}: {v!r},")
    print("}")


def test_new_options_are_validated_and_reported(client) -> None:
    base = {"sample": "still-life", "width": 32, "height": 24}
    for bad, loc in (
        ({"method": "hbao", "thickness": 1.0}, "thickness applies"),
        ({"method": "gtao", "thickness": -1}, "greater than or equal to 0"),
        ({"method": "gtao", "thickness": 11}, "less than or equal to 10"),
        ({"normal_encoding": "spherical"}, "'camera' or 'view'"),
    ):
        r = client.post("/v1/render", data={"params": json.dumps({**base, **bad})})
        assert r.status_code == 422 and loc in r.text, (bad, r.text)
    r = client.post(
        "/v1/render",
        data={"params": json.dumps({**base, "method": "gtao", "thickness": 2.0, "normal_encoding": "view"})},
    )
    assert r.status_code == 200, r.text
    meta = r.json()["meta"]
    assert meta["normal_encoding"] == "view" and meta["params"]["thickness"] == 2.0


def test_normal_png_is_camera_space_under_either_encoding(client) -> None:
    """normal.png stays camera-space n*0.5+0.5 with the view encoding: the same image as the camera
    encoding's wherever that one is exact, and only the view one shows normals with z < 0 (blue < 128)."""
    s = S.wide_normals()
    shot = s.shot("fov120")
    imgs = {}
    for enc in ("camera", "view"):
        params = {
            "camera": {
                "eye": list(shot.camera.eye),
                "target": list(shot.camera.target),
                "fov_y_deg": shot.camera.fov_y_deg,
            },
            "width": 160,
            "height": 120,
            "method": "hemisphere",
            "normal_encoding": enc,
            # the full mesh: the bound below is the two packings' rounding on its normals (at this size the
            # level of detail would draw a 1/16 copy, whose normals are not the ones it was measured on)
            "lod": "off",
        }
        obj = _obj(s.geometry.vertices, s.geometry.faces)
        r = client.post("/v1/render", files={"mesh": ("n.obj", obj)}, data={"params": json.dumps(params)})
        assert r.status_code == 200, r.text
        imgs[enc] = _check_images(r.json(), 160, 120)
    cam_n, view_n = imgs["camera"]["normal"].astype(int), imgs["view"]["normal"].astype(int)
    assert np.array_equal(imgs["camera"]["depth"], imgs["view"]["depth"])
    surface = cam_n[..., 3] == 255
    # where the normal's camera-space z >= 0.2 both encodings are exact up to their 8-bit rounding (in two
    # different frames, through z rebuilt from x, y): measured at most 5 codes apart, 99% within 2
    exact = surface & (view_n[..., 2] >= 128 + 26)
    diff = np.abs(cam_n[..., :3] - view_n[..., :3]).max(axis=-1)[exact]
    assert np.percentile(diff, 99) <= 2 and diff.max() <= 6
    # normals with z < 0: the camera encoding rebuilds z >= 0 (blue >= 128), the view encoding keeps them
    away = surface & (view_n[..., 2] < 128 - 13)  # z < -0.1
    assert cam_n[..., 2][surface].min() >= 128 and away.sum() > 10
    assert np.all(cam_n[..., 2][away] > 128)  # mirrored: z > 0 where it is < -0.1


def _obj(v: np.ndarray, f: np.ndarray) -> bytes:
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in v]
    return "\n".join([*lines, *(f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f)]).encode()
