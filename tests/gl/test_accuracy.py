"""Every AO method at its default preset against the ray-traced reference on small bench views (128x128):
an error bound per method and view, set from the measured value with a margin (measured x 1.25 + 0.005),
so that a real regression fails; GTAO against the hemisphere on the held-out views; `auto` keeps its word.

References come from bench/reference_cache.py (.cache/reference/); from a fresh clone they are computed
here at REFERENCE_RAYS (a few seconds in all at this size).
"""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest
from scipy import ndimage

from bench import reference_cache
from bench.harness import ao_of, eval_mask, job_for, metrics
from bench.samples import sample_job
from bench.scenes import HELD_OUT, bench_views, missing_meshes
from service.render import auto, packing
from service.render.methods import METHODS

SIZE = 128
REFERENCE_RAYS = 256
# spot ships in meshes/; the bunny is extra coverage from ../shared/meshes (skipped, saying so, when absent).
VIEWS = ["crease/front", "sphere-floor/low", "cornell/front", "spot/three-quarter", "stanford-bunny/front"]
METHODS_SCORED = ("hemisphere", "hbao", "gtao", "ssrt", "rtao")

# RMSE measured at 128x128 with the tuned defaults (denoiser on), per method and view; `python -m
# tests.test_accuracy` re-measures.
# The hemisphere's, hbao's and gtao's re-measured with the jitter paired with the rotations as Hammersley's set
# (methods.step_jitter): within 2% but gtao's spot (0.0249 -> 0.0258) and crease (0.0158 -> 0.0161).
MEASURED = {
    "hemisphere": {  # its range check halved edge-on (before: 0.0392, 0.0452, 0.1228, 0.0313, 0.0605)
        "crease/front": 0.031,
        "sphere-floor/low": 0.0449,
        "cornell/front": 0.1081,
        "spot/three-quarter": 0.0314,
        "stanford-bunny/front": 0.0604,
    },
    "hbao": {  # then its slices drawn by their weight (before: 0.0282, 0.0862, 0.0954, 0.0371, 0.0596)
        "crease/front": 0.0283,
        "sphere-floor/low": 0.086,
        "cornell/front": 0.0953,
        "spot/three-quarter": 0.037,
        "stanford-bunny/front": 0.0605,
    },
    "gtao": {  # then its slices drawn by their weight (before: 0.0156, 0.0574, 0.0895, 0.025, 0.0368)
        "crease/front": 0.0161,
        "sphere-floor/low": 0.0583,
        "cornell/front": 0.0886,
        "spot/three-quarter": 0.0258,
        "stanford-bunny/front": 0.0365,
    },
    "ssrt": {  # medium at 4 rays (3 before: 0.0116, 0.0129, 0.0282, 0.0158, 0.03)
        "crease/front": 0.0098,
        "sphere-floor/low": 0.0101,
        "cornell/front": 0.0245,
        "spot/three-quarter": 0.0139,
        "stanford-bunny/front": 0.0278,
    },
    "rtao": {  # its pixels' screen pattern (ray_pattern.screen_randoms; before: 0.0077, 0.0084, 0.0169, 0.0106, 0.0215)
        "crease/front": 0.0062,
        "sphere-floor/low": 0.0063,
        "cornell/front": 0.014,
        "spot/three-quarter": 0.0087,
        "stanford-bunny/front": 0.0203,
    },
}

# rtao/medium at half resolution (what a request naming no method gets on llvmpipe, docs/accuracy.md) at
# HALF_SIZE, its AO at half that: its a-trous runs its half-resolution schedule (denoise.ATROUS.half_steps;
# with the full frame's schedule there: 0.0088, 0.0097, 0.0199, 0.013, 0.0237). With the screen pattern (before,
# the hash's white noise: 0.0079, 0.0095, 0.0159, 0.0116, 0.0227):
HALF_SIZE = 256
MEASURED_HALF = {
    "crease/front": 0.0067,
    "sphere-floor/low": 0.0067,
    "cornell/front": 0.0137,
    "spot/three-quarter": 0.0102,
    "stanford-bunny/front": 0.0218,
}


def bound(measured: float) -> float:
    return measured * 1.25 + 0.005


@cache
def _views(name: str) -> tuple:
    return tuple(bench_views(names=[name]))


def _view(name: str):
    found = _views(name)
    if not found:
        mesh = f"{name.split('/')[0]}.obj"
        pytest.skip(f"extra coverage: {name} needs {mesh} from ../shared/meshes (absent beside this checkout)")
    (bv,) = found
    return bv


def _scored(pipeline, name: str, method: str, size: int = SIZE, **changes) -> dict[str, float]:
    bv = _view(name)
    job = dataclasses.replace(job_for(bv, size, method), **changes)
    ref = reference_cache.reference(bv.scene.geometry, job.camera, bv.scene.radius, REFERENCE_RAYS)
    res = pipeline.render(job)
    return metrics(ao_of(res), ref["ao"], eval_mask(res.gbuffer, ref, job.camera))


@pytest.mark.parametrize("method", METHODS_SCORED)
@pytest.mark.parametrize("view", VIEWS)
def test_default_preset_within_its_error_bound(pipeline, method: str, view: str) -> None:
    m = _scored(pipeline, view, method)
    assert np.isfinite(m["rmse"]) and m["pixels"] > 2000
    assert m["rmse"] <= bound(MEASURED[method][view]), (method, view, m["rmse"])


@pytest.mark.parametrize("view", VIEWS)
def test_rtao_at_half_resolution_within_its_error_bound(pipeline, view: str) -> None:
    m = _scored(pipeline, view, "rtao", HALF_SIZE, ao_scale=0.5)
    assert np.isfinite(m["rmse"]) and m["pixels"] > 8000
    assert m["rmse"] <= bound(MEASURED_HALF[view]), (view, m["rmse"])


# rtao's mean signed error over the pixels within 2 of a crease (a normal turning by more than 45 degrees
# between neighbours), at half resolution (the default's path) and at full with 4 rays. Measured: the a-trous
# taking the weighted mean biased them open, as its taps keep one face there and AO rises away from a concave
# crease, +0.0358 / +0.0204 (half resolution's extent 0.7; at 0.5 +0.0253 / +0.0152) and +0.0201 / +0.0205;
# its local-linear fit (denoise.py: slope_ridge) +0.0158 / +0.0079 and +0.0109 / +0.0122; its step-1 pass's extent
# then across the view ray (filters.py: ATROUS) +0.0127 / +0.0128 at full resolution (more of a face's taps).
CREASE_BIAS = {
    ("crease/front", 0.5): 0.0158,
    ("cornell/front", 0.5): 0.0079,
    ("crease/front", 1.0): 0.0109,
    ("cornell/front", 1.0): 0.0122,
}


def near_crease(gbuffer: np.ndarray, mask: np.ndarray, pixels: float = 2.0) -> np.ndarray:
    """The pixels of ``mask`` within ``pixels`` of one whose normal and a neighbour's are > 45 degrees apart."""
    n = packing.unpack_normal(gbuffer)
    edge = np.zeros_like(mask)
    for a, b in ((np.s_[:, :-1], np.s_[:, 1:]), (np.s_[:-1, :], np.s_[1:, :])):
        turn = ((n[a] * n[b]).sum(-1) < np.cos(np.radians(45))) & mask[a] & mask[b]
        edge[a] |= turn
        edge[b] |= turn
    return mask & (ndimage.distance_transform_edt(~edge) < pixels)


@pytest.mark.parametrize(("view", "ao_scale"), list(CREASE_BIAS))
def test_rtao_keeps_concave_creases_dark(pipeline, view: str, ao_scale: float) -> None:
    bv = _view(view)
    size, samples = (HALF_SIZE, 16) if ao_scale < 1 else (SIZE, 4)
    job = dataclasses.replace(job_for(bv, size, "rtao"), samples=samples, ao_scale=ao_scale)
    ref = reference_cache.reference(bv.scene.geometry, job.camera, bv.scene.radius, REFERENCE_RAYS)
    res = pipeline.render(job)
    near = near_crease(res.gbuffer, eval_mask(res.gbuffer, ref, job.camera))
    assert near.sum() > 400
    bias = float((ao_of(res) - ref["ao"])[near].mean())
    assert abs(bias) <= CREASE_BIAS[view, ao_scale] * 1.25 + 0.002, (view, ao_scale, bias)


REAL_HELD_OUT = ("stanford-bunny", "teapot", "rocker-arm")


def _hemisphere_given_gtaos_time() -> tuple[str, int]:
    """The hemisphere's cheapest preset whose frame (method_table.json, denoiser on, full resolution) takes at
    least gtao's default one's (its ultra if none does), and its samples."""
    entries = auto.load_table()["classes"][auto.SOFTWARE]["entries"]
    full = [e for e in entries if e["blur"] and e["resolution"] == "full"]
    gtao_ms = next(e["ms"] for e in full if e["method"] == "gtao" and e["preset"] == METHODS["gtao"].default_preset)
    hemi = sorted((e for e in full if e["method"] == "hemisphere"), key=lambda e: e["ms"])
    pick = next((e for e in hemi if e["ms"] >= gtao_ms), hemi[-1])
    return pick["preset"], pick["samples"]


@pytest.mark.parametrize("views", ["procedural", "all"])
def test_gtao_beats_hemisphere_on_held_out_views_at_comparable_time(pipeline, views: str) -> None:
    """gtao at its default preset against the hemisphere given at least gtao's time (its cheapest preset whose
    stored frame is no faster: ultra in the chart's runs so far, 34-36 ms against gtao's 27-29, high 20), on the
    held-out procedural scenes (always; measured RMSE 0.050 against 0.064, at medium 0.064) and on all
    held-out views, the real scans of ../shared/meshes included (extra coverage; 0.046 against 0.057). A bound
    on gtao's cost beside the hemisphere's preset of equal fetches (2.1x its AO pass at the last) rose with
    each gtao change and guarded little; the hemisphere's preset hardly moves its error (24.47 -> 24.50 dB
    pooled, low to ultra)."""
    if views == "all" and missing_meshes():
        pytest.skip(f"extra coverage: {', '.join(missing_meshes())} of ../shared/meshes are absent")
    preset, samples = _hemisphere_given_gtaos_time()
    mse = {"gtao": [], "hemisphere": []}
    for bv in bench_views(HELD_OUT):
        if views == "procedural" and bv.scene.name in REAL_HELD_OUT:
            continue
        mse["gtao"].append(_scored(pipeline, bv.name, "gtao")["mse"])
        mse["hemisphere"].append(_scored(pipeline, bv.name, "hemisphere", samples=samples)["mse"])
    rmse = {k: float(np.mean(v)) ** 0.5 for k, v in mse.items()}
    assert rmse["gtao"] < rmse["hemisphere"], (rmse, preset)


@pytest.mark.parametrize("view", ["crease/front", "sphere-floor/low", "cornell/front", "spot/three-quarter"])
def test_rtaos_screen_pattern_beats_white_noise_under_its_denoiser(pipeline, monkeypatch, view: str) -> None:
    """rtao's pixels take their ray patterns' shift and rotation from a lattice across the screen
    (ray_pattern.screen_randoms), so the a-trous averages pixels whose patterns complement each other. Its
    MSE against the hash's white noise (the tracer prepared without the grid), at its default preset at full
    and at half resolution: measured 0.57-0.69 and 0.50-0.78 on these views."""
    import service.render.raytrace as rt

    screen = [_scored(pipeline, view, "rtao")["mse"], _scored(pipeline, view, "rtao", HALF_SIZE, ao_scale=0.5)["mse"]]
    prepare = rt.Tracer.prepare
    monkeypatch.setattr(rt.Tracer, "prepare", lambda self, *a, grid_width=None, **k: prepare(self, *a, **k))
    white = [_scored(pipeline, view, "rtao")["mse"], _scored(pipeline, view, "rtao", HALF_SIZE, ao_scale=0.5)["mse"]]
    assert screen[0] < 0.8 * white[0] and screen[1] < 0.85 * white[1], (screen, white)


def test_rtao_converges_to_the_reference_with_rays(pipeline) -> None:
    errs = [_scored(pipeline, "crease/front", "rtao", samples=n, blur=False)["rmse"] for n in (4, 16, 64)]
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.03


if __name__ == "__main__":  # re-measure: prints MEASURED for this file
    from service.render.cpu_methods import register_cpu_methods
    from service.render.pipeline import Pipeline, create_context

    ctx = create_context()
    p = Pipeline(ctx)
    register_cpu_methods(p)
    print("MEASURED = {")
    for method in METHODS_SCORED:
        print(f"    {method!r}: {{")
        for view in VIEWS:
            print(f"        {view!r}: {round(_scored(p, view, method)['rmse'], 4)},")
        print("    },")
    print("}")
    print("MEASURED_HALF = {")
    for view in VIEWS:
        print(f"    {view!r}: {round(_scored(p, view, 'rtao', HALF_SIZE, ao_scale=0.5)['rmse'], 4)},")
    print("}")


@pytest.mark.parametrize("method", ["hbao", "gtao"])
def test_a_preset_changes_the_noise_not_the_answer(pipeline, method: str) -> None:
    """The horizon methods' 16-sample preset (one direction pair / one slice a pixel) has the expectation of
    their 64-sample one: what a pixel adds is weighed by its direction's share of the integral over the
    expected weight (shaders/ao_hbao.frag, ao_gtao.frag), not over the pixel's own weights, which cancelled
    with one pair or slice. On three samples at 256², the 17-pixel low-pass of 16 less 64 samples, in
    thousandths (RMS / 99th percentile / mean), measured: hbao 2.7 / 10.2 / +0.4 at most, gtao 4.1 / 15.5 /
    -0.4 (the hemisphere's, whose kernel never had the ratio, 1.8 / 6.2 / +0.05); dividing by the pixel's own
    weights it was hbao 10.1 / 30.9 / +2.9, gtao 14.8 / 51.5 / +3.4."""
    for name in ("cornell-box", "stairs", "still-life"):
        job = sample_job(name, 256, method)
        res = pipeline.render(job)
        diff = ao_of(res) - ao_of(pipeline.render(dataclasses.replace(job, samples=64)))
        inner = ndimage.binary_erosion(packing.unpack_mask(res.gbuffer), iterations=8)
        share = np.maximum(ndimage.uniform_filter(inner * 1.0, 17), 1e-9)
        low = 1000 * ndimage.uniform_filter(np.where(inner, diff, 0.0), 17) / share
        keep = ndimage.binary_erosion(inner, iterations=8)
        rms, p99 = float(np.sqrt(np.mean(low[keep] ** 2))), float(np.percentile(np.abs(low[keep]), 99))
        mean = 1000 * float(diff[inner].mean())
        assert rms < 5.0 and p99 < 18.0 and abs(mean) < 1.5, (name, rms, p99, mean)


def test_gtao_keeps_the_walls_it_sees_edge_on(pipeline, monkeypatch) -> None:
    """gtao's thin-occluder guess falls to EDGE_FLOOR of itself for a surface seen edge-on that faces the
    pixel (shaders/ao_gtao.frag; packing.glsl and packing.py: edge_on_share): a wall receding
    from a crease is not a slat. Against the guess in full (EDGE_FLOOR 1, as before), measured at 128²
    (RMSE): crease/front 0.0185 -> 0.0162, crease/grazing 0.0273 -> 0.0217, stairs/side 0.0394 -> 0.0376,
    cornell/front 0.1019 -> 0.0991, each less too open; what it costs, where a slat's side face is seen
    edge-on: slats/front 0.1185 -> 0.1335 (1.13x). Since gtao guesses the solid behind an occluder beyond R,
    which darkens some of the same walls: 0.0173 -> 0.0156, 0.0194 -> 0.0173, 0.0383 -> 0.0373, 0.0901 ->
    0.0895 (its bias +0.0308 -> +0.0269), slats/front 0.1272 -> 0.1434."""
    monkeypatch.setitem(
        METHODS,
        "gtao-full-guess",
        dataclasses.replace(METHODS["gtao"], name="gtao-full-guess", defines=(("EDGE_FLOOR", 1),)),
    )
    ratios = {}
    for view in ("crease/front", "crease/grazing", "stairs/side", "cornell/front", "slats/front"):
        now = _scored(pipeline, view, "gtao")
        before = _scored(pipeline, view, "gtao-full-guess")
        ratios[view] = now["rmse"] / before["rmse"]
        if view != "slats/front":
            assert now["bias"] < before["bias"], (view, now["bias"], before["bias"])
    assert ratios["crease/front"] < 0.93 and ratios["crease/grazing"] < 0.94, ratios
    assert ratios["stairs/side"] < 0.985 and ratios["cornell/front"] < 0.997, ratios
    assert ratios["slats/front"] < 1.2, ratios


def test_the_hemisphere_keeps_the_walls_it_sees_edge_on(pipeline, monkeypatch) -> None:
    """The hemisphere's range check counts half an occluder's depth offset where its surface is seen edge-on
    and faces the pixel (shaders/ao_hemisphere.frag: EDGE_DEPTH_SHARE). Against the check in full, measured
    at 128² (RMSE): crease/front 0.0397 -> 0.0309, crease/grazing 0.0653 -> 0.0547, cornell/front 0.1214 ->
    0.1076, stairs/side 0.0659 -> 0.0630; what it costs, where a grazing floor meets a wall at the wide radius:
    crease-wide/grazing 0.1302 -> 0.1372 (1.05x, darker)."""
    full = dataclasses.replace(METHODS["hemisphere"], name="hemisphere-full-range", defines=(("EDGE_DEPTH_SHARE", 1),))
    monkeypatch.setitem(METHODS, "hemisphere-full-range", full)
    ratios = {}
    for view in ("crease/front", "crease/grazing", "cornell/front", "stairs/side", "crease-wide/grazing"):
        ratios[view] = _scored(pipeline, view, "hemisphere")["rmse"] / _scored(pipeline, view, full.name)["rmse"]
    assert ratios["crease/front"] < 0.85 and ratios["crease/grazing"] < 0.9, ratios
    assert ratios["cornell/front"] < 0.93 and ratios["stairs/side"] < 0.98, ratios
    assert ratios["crease-wide/grazing"] < 1.1, ratios


def test_hbao_weighs_receding_walls_and_fades_slats(pipeline, monkeypatch) -> None:
    """hbao's attenuation weighs a sample at its distance with the depth offset grown by a thin-occluder guess
    and shrunk where the sample's surface is seen edge-on and faces the pixel (shaders/ao_hbao.frag:
    weighed_distance). Against the true distance (THIN_GUESS 0, EDGE_SHARE 1), measured at 128² (RMSE):
    crease/front 0.0333 -> 0.0279, crease/grazing 0.0366 -> 0.0260, cornell/front 0.1173 -> 0.1066,
    stairs/side 0.0664 -> 0.0608, and the slats, too dark before (bias -0.030), 0.0837 -> 0.0689; what it
    costs: boxes/above 0.0774 -> 0.0779."""
    true = dataclasses.replace(
        METHODS["hbao"], name="hbao-true-distance", defines=(("THIN_GUESS", 0), ("EDGE_SHARE", 1))
    )
    monkeypatch.setitem(METHODS, true.name, true)
    ratios = {}
    for view in ("crease/front", "crease/grazing", "cornell/front", "stairs/side", "slats/front", "boxes/above"):
        ratios[view] = _scored(pipeline, view, "hbao")["rmse"] / _scored(pipeline, view, true.name)["rmse"]
    assert ratios["crease/front"] < 0.9 and ratios["crease/grazing"] < 0.8 and ratios["cornell/front"] < 0.95, ratios
    assert ratios["stairs/side"] < 0.95 and ratios["slats/front"] < 0.88 and ratios["boxes/above"] < 1.03, ratios


def test_hbao_and_gtao_guess_the_solid_behind_an_occluder_beyond_r(pipeline, monkeypatch) -> None:
    """hbao and gtao take a sample beyond R as the front of a solid BEHIND_R x R deep (hbao 1, gtao 0.5; at most
    BEHIND_DEPTH of its depth) and raise the horizon with its eye ray's part within R (shaders/packing.glsl:
    behind_span; its twin horizon_weights.behind_points). Against no guess (BEHIND_R 0), measured at 128²
    (RMSE): hbao sphere-floor/low 0.1055 -> 0.0859 (the contact shadow), cornell/front 0.1066 -> 0.0953,
    teapot/top 0.0466 -> 0.0253, spot/low-left 0.0626 -> 0.0503; what it costs: the slats, thin, 0.0689 ->
    0.0982 (too dark behind them), crease-wide/grazing 0.0336 -> 0.0390. gtao: sphere-floor/low 0.0924 ->
    0.0574, cornell/front 0.0991 -> 0.0895, teapot/top 0.0446 -> 0.0169, boxes/above 0.0541 -> 0.0429; the
    slats 0.1335 -> 0.1434."""
    bounds = {
        "hbao": {"sphere-floor/low": 0.88, "cornell/front": 0.93, "teapot/top": 0.65, "spot/low-left": 0.85},
        "gtao": {"sphere-floor/low": 0.7, "cornell/front": 0.94, "teapot/top": 0.45, "boxes/above": 0.84},
    }
    costs = {"hbao": {"slats/front": 1.5, "crease-wide/grazing": 1.22}, "gtao": {"slats/front": 1.12}}
    for method in ("hbao", "gtao"):
        off = dataclasses.replace(METHODS[method], name=f"{method}-no-solid-behind", defines=(("BEHIND_R", 0.0),))
        monkeypatch.setitem(METHODS, off.name, off)
        for view, most in {**bounds[method], **costs[method]}.items():
            ratio = _scored(pipeline, view, method)["rmse"] / _scored(pipeline, view, off.name)["rmse"]
            assert ratio < most, (method, view, ratio)
