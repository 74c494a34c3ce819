"""The AO methods as units: registry and tuned defaults, determinism, no NaN or self-occlusion on open
geometry, the CPU methods' plumbing (tracer cache, reference alignment), and `auto` (table, planning, API)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from service.render import auto, packing
from service.render.cpu_methods import TracerCache
from service.render.job import MeshData, RenderJob
from service.render.methods import METHODS
from service.render.raytrace import Tracer, reference_ao
from service.request.params import RenderParams
from service.scene import camera as cm
from service.scene.mesh import geometry_from_arrays
from service.scene.samples import box, combine, sphere
from tests.conftest import ao_float, make_camera, render

ROOT = Path(__file__).resolve().parents[2]
ALL = tuple(METHODS)
GL = tuple(m for m in METHODS if METHODS[m].shader is not None)


def _crease():
    return combine([box((6, 0.1, 6), (0, -0.05, 0)), box((6, 4, 0.1), (0, 2, -2.05))], "methods-crease")


def test_registry_presets_and_tuned_defaults() -> None:
    assert {"hemisphere", "hbao", "gtao", "rtao", "reference"} <= set(METHODS)
    for m in METHODS.values():
        assert set(m.presets) == {"low", "medium", "high", "ultra"}
        assert list(m.presets.values()) == sorted(m.presets.values())
        assert m.default_samples <= m.max_samples
    # The defaults are what bench/tune.py chose (rerun it after changing a shader, then copy them over).
    tuned = json.loads((ROOT / "bench" / "tuning_results.json").read_text())
    for name in ("hemisphere", "hbao", "gtao", "ssrt", "rtao"):
        assert METHODS[name].params == pytest.approx(tuned[name]["params"]), name
    assert not METHODS["reference"].blurred


@pytest.mark.parametrize("method", ALL)
def test_same_request_gives_byte_identical_ao(pipeline, method: str) -> None:
    g = _crease()
    camera = make_camera(g, eye=(0.4, 1.5, 2.5), target=(0, 0.2, -2.0), width=96, height=80)
    samples = 16 if method == "reference" else None
    a = render(pipeline, g, camera, method=method, samples=samples, outputs=("ao",))
    b = render(pipeline, g, camera, method=method, samples=samples, outputs=("ao",))
    assert a.ao is not None and np.array_equal(a.ao, b.ao)
    assert np.array_equal(a.gbuffer, b.gbuffer)
    mask = packing.unpack_mask(a.gbuffer)
    assert np.all(a.ao[~mask] == 255)
    assert a.ao[mask].min() < 230  # the crease is there


@pytest.mark.parametrize("method", ALL)
@pytest.mark.parametrize("radius", [0.02, 3.0])
def test_convex_object_is_open_and_has_no_nan(pipeline, method: str, radius: float) -> None:
    """A lone sphere has AO 1 everywhere. A NaN in a shader reads back as 0 (or garbage) in the R8
    target, self-occlusion as a dark patch: both fail here, at a tiny and a huge radius, head-on and
    at the silhouette (normals perpendicular to the view)."""
    g = combine([sphere(0.5, (0, 0, 0), subdivisions=5)], "methods-sphere")
    camera = make_camera(g, eye=(0.0, 0.3, 2.0), target=(0, 0, 0), width=96, height=96)
    res = render(
        pipeline,
        g,
        camera,
        method=method,
        radius=radius,
        blur=False,
        outputs=("ao",),
        samples=16 if method == "reference" else None,
    )
    from scipy.ndimage import binary_erosion

    inner = binary_erosion(packing.unpack_mask(res.gbuffer), iterations=2)
    ao = ao_float(res)
    assert inner.sum() > 2000
    assert ao[inner].min() >= (0.9 if METHODS[method].shader else 0.97), (method, radius, ao[inner].min())
    if METHODS[method].shader is None:
        job = RenderJob(
            g.mesh_id,
            camera,
            method,
            8,
            radius,
            False,
            ("ao",),
            mesh=MeshData.of(g),
        )
        raw = pipeline.cpu_methods[method](job, res.gbuffer, pipeline.mesh_data(g.mesh_id)).ao
        assert raw.dtype == np.float32 and np.all(np.isfinite(raw))


@pytest.mark.parametrize("method", ["hbao", "gtao"])
@pytest.mark.parametrize("elevation_deg", [45.0, 10.0])
def test_flat_plane_is_open_at_every_angle(pipeline, method: str, elevation_deg: float) -> None:
    q = np.array([[-100, 0, -100], [-100, 0, 100], [100, 0, 100], [100, 0, -100]], float)
    g = geometry_from_arrays(q, np.array([[0, 1, 2], [0, 2, 3]]), normals="flat")
    el = np.radians(elevation_deg)
    camera = make_camera(g, eye=(0.0, 2 * np.sin(el), 2 * np.cos(el)), target=(0, 0, 0), width=160, height=120)
    for blur in (False, True):
        res = render(pipeline, g, camera, method=method, radius=0.5, blur=blur, outputs=("ao",))
        mask = packing.unpack_mask(res.gbuffer)
        assert ao_float(res)[mask].min() >= 0.98, (method, elevation_deg, blur)


def test_reference_method_is_the_ray_traced_reference_on_the_gbuffer_pixels(pipeline) -> None:
    g = _crease()
    camera = make_camera(g, eye=(0.4, 1.5, 2.5), target=(0, 0.2, -2.0), width=64, height=48)
    res = render(pipeline, g, camera, method="reference", samples=64, radius=0.5, blur=False, outputs=("ao",))
    o, d = cm.pixel_rays_world(camera)
    direct = reference_ao(Tracer(g.vertices, g.faces), o, d, 0.5, 64, seed=0)["ao"].reshape(48, 64)
    mask = packing.unpack_mask(res.gbuffer)
    expect = np.where(mask, np.clip(np.floor(direct * 255 + 0.5), 0, 255), 255)
    assert np.array_equal(res.ao, expect.astype(np.uint8))


def test_tracer_cache_is_bounded_and_reused() -> None:
    cache = TracerCache(2)
    meshes = []
    for i in range(3):
        g = combine([box((1, 1, 1), (i, 0, 0))], f"cache-{i}")
        meshes.append(MeshData.of(g))
    t0 = cache.get(meshes[0])
    assert cache.get(meshes[0]) is t0
    cache.get(meshes[1])
    cache.get(meshes[0])  # most recently used: meshes[1] goes first
    cache.get(meshes[2])
    assert len(cache) == 2 and meshes[0].mesh_id in cache and meshes[1].mesh_id not in cache


def test_a_traced_frame_builds_its_scene_beside_the_raster_passes(pipeline, monkeypatch) -> None:
    """The first frame a CPU method traces for a mesh starts Embree's scene in a thread when the mesh
    reaches the worker (TracerCache.prefetch), and its trace takes that scene; a screen-space frame starts
    none. (A 1.1M-triangle scan's first 512² view: 1.74 -> 1.39 s, its BVH built beside the level.)"""
    import threading

    from service.render import cpu_methods

    built: list[str] = []
    modes: list[bool] = []
    real = cpu_methods.Tracer

    def tracer(vertices, faces, robust=True):
        built.append(threading.current_thread().name)
        modes.append(robust)
        return real(vertices, faces, robust)

    monkeypatch.setattr(cpu_methods, "Tracer", tracer)
    for name, method in (("prefetch-screen", "hemisphere"), ("prefetch-traced", "rtao"), ("prefetch-ref", "reference")):
        g = combine([box((1, 1, 1), (0, 0, 0)), box((4, 0.1, 4), (0, -0.55, 0))], name)
        camera = make_camera(g, eye=(1.5, 1.2, 2.0), target=(0, 0, 0), width=48, height=32)
        before = len(built)
        render(pipeline, g, camera, method=method, radius=0.5)
        render(pipeline, g, camera, method=method, radius=0.5)  # the cached scene: no second build
        assert len(built) - before == (0 if method == "hemisphere" else 1), (method, built)
        assert all(b.startswith("bvh") for b in built)  # built by the prefetch's thread, not by the trace
    # rtao's scene without Embree's robust mode, the reference's with it (embree_native)
    assert modes == [False, True]
    # a job whose worker holds no mesh data (it resends it) starts nothing
    g = combine([box((1, 1, 1), (0, 0, 0))], "prefetch-job")
    camera = make_camera(g, (1.5, 1.2, 2.0), (0, 0, 0))
    job = RenderJob(g.mesh_id, camera, "rtao", samples=4, radius=0.5, blur=True, outputs=("ao",))
    cache = cpu_methods.TracerCache(1)
    cache.prefetch(job, None)
    assert len(cache) == 0 and not cache._pending


def test_rtao_lifts_origins_off_a_quantised_surface(pipeline) -> None:
    """A far plane quantises depth coarsely; without the lift rebuilt points fall behind the surface and
    read as occluded."""
    q = np.array([[-50, 0, -50], [-50, 0, 50], [50, 0, 50], [50, 0, -50]], float)
    g = geometry_from_arrays(q, np.array([[0, 1, 2], [0, 2, 3]]), normals="flat")
    camera = make_camera(g, eye=(0.0, 1.0, 2.0), target=(0, 0, -3), width=96, height=64)
    res = render(pipeline, g, camera, method="rtao", radius=0.5, blur=False, outputs=("ao",))
    assert ao_float(res)[packing.unpack_mask(res.gbuffer)].min() == 1.0


# -- auto ------------------------------------------------------------------------------------------------


def _entries(blur: bool = True, resolutions: tuple[str, ...] = ("full",)) -> list[dict]:
    return [
        e
        for e in auto.load_table()["classes"][auto.SOFTWARE]["entries"]
        if e["blur"] == blur and e.get("resolution", "full") in resolutions
    ]


def test_method_table_covers_every_method_and_preset() -> None:
    table = auto.load_table()
    assert auto.SOFTWARE in table["classes"]
    keys = {(e["method"], e["preset"], e["blur"]) for e in _entries(True) + _entries(False)}
    for name in ("hemisphere", "hbao", "gtao", "ssrt", "rtao"):
        for preset in METHODS[name].presets:
            assert {(name, preset, True), (name, preset, False)} <= keys
    for e in _entries():
        assert e["samples"] == METHODS[e["method"]].presets[e["preset"]]
        assert e["ms"] > 0 and np.isfinite(e["psnr"])


@pytest.mark.parametrize("blur", [True, False])
def test_auto_picks_the_cheapest_entry_meeting_the_target(blur: bool) -> None:
    entries = _entries(blur)
    for target in sorted({e["psnr"] for e in entries})[::3]:
        c = auto.choose(target, "llvmpipe (LLVM 15.0.6, 256 bits)", blur)
        assert c.psnr >= target and c.hardware == auto.SOFTWARE
        assert all(e["ms"] >= c.ms for e in entries if e["psnr"] >= target)
        assert f"{c.method}/{c.preset}" in c.note
    top = max(e["psnr"] for e in entries)
    c = auto.choose(top + 10, "llvmpipe", blur)
    assert c.psnr == top and "nothing reaches" in c.note


def test_auto_hardware_class_and_fallback() -> None:
    assert auto.hardware_class("llvmpipe (LLVM 15.0.6, 256 bits)") == auto.SOFTWARE
    assert auto.hardware_class("softpipe") == auto.SOFTWARE
    assert auto.hardware_class("NVIDIA H100 80GB HBM3/PCIe/SSE2") == auto.GPU
    assert auto.hardware_class("unknown") == auto.UNKNOWN
    if auto.GPU not in auto.load_table()["classes"]:
        c = auto.choose(20.0, "NVIDIA H100 80GB HBM3/PCIe/SSE2")
        assert c.hardware == auto.SOFTWARE and "no gpu measurements" in c.note


def test_auto_in_the_schema_and_in_planning() -> None:
    with pytest.raises(ValidationError):
        RenderParams.model_validate({"method": "auto", "samples": 8})
    with pytest.raises(ValidationError):
        RenderParams.model_validate({"method": "gtao", "target_psnr": 30})
    from service.request.plan import plan
    from service.request.resolve import Resolved
    from service.scene.samples import get_sample
    from service.settings import Settings

    s = get_sample("crease")
    p = RenderParams.model_validate(
        {"method": "auto", "target_psnr": 22.0, "sample": "crease", "width": 32, "height": 32}
    )
    (job,) = plan(p, Resolved(s.geometry, s, 0.0), Settings(_env_file=None), renderer="llvmpipe")
    c = auto.choose(22.0, "llvmpipe")
    assert (job.method, job.samples) == (c.method, c.samples) and job.note == c.note
    ref = RenderParams.model_validate({"method": "reference", "sample": "crease", "width": 32, "height": 32})
    (rjob,) = plan(ref, Resolved(s.geometry, s, 0.0), Settings(_env_file=None))
    assert rjob.blur is False  # the ground truth is never blurred


def test_auto_through_the_api_reports_its_choice(client) -> None:
    target = sorted(e["psnr"] for e in _entries())[len(_entries()) // 2]
    params = {"method": "auto", "target_psnr": target, "sample": "crease", "width": 64, "height": 64}
    r = client.post("/v1/render", data={"params": json.dumps(params)})
    assert r.status_code == 200, r.text
    meta = r.json()["meta"]
    c = auto.choose(target, meta["renderer"])
    assert meta["method"] == c.method and meta["samples"] == c.samples
    assert meta["note"].startswith("auto: ") and c.psnr >= target


def _limit(e: dict, budget: float) -> float:
    """An entry's cost bound about the budget: wider for the last chart's choice (auto.DEFAULT_COST_BAND)."""
    return budget * (1 + auto.DEFAULT_COST_BAND if e.get("incumbent") else 1 - auto.DEFAULT_COST_BAND)


def test_default_is_the_most_accurate_entry_within_the_cost_budget() -> None:
    """What a request naming no method gets: the best held-out PSNR the table offers at about
    DEFAULT_COST_FACTOR x the old default's (hemisphere medium) time (within the band about it)."""
    for blur in (True, False):
        entries = _entries(blur)
        base = next(e for e in entries if (e["method"], e["preset"]) == auto.DEFAULT_BASELINE)
        budget = auto.DEFAULT_COST_FACTOR * base["ms"]
        c = auto.default_choice("llvmpipe (LLVM 15.0.6, 256 bits)", blur)
        assert c.ms <= budget * (1 + auto.DEFAULT_COST_BAND)
        assert all(e["psnr"] <= c.psnr for e in entries if e["ms"] <= _limit(e, budget))
        assert c.psnr >= base["psnr"]  # never worse than the old default
        assert c.note.startswith("default (no method given): ") and f"{c.method}/{c.preset}" in c.note


def test_the_default_keeps_its_place_within_the_band(monkeypatch) -> None:
    """The band about the budget: the last chart's choice (incumbent) stays while it costs up to 1.1 x the
    budget; another entry must come in under 0.9 x to take its place, however accurate."""
    base = {"method": "hemisphere", "preset": "medium", "samples": 16, "blur": True, "ms": 20.0, "psnr": 24.0}

    def entry(preset: str, ms: float, psnr: float, incumbent: bool = False) -> dict:
        e = {"method": "rtao", "preset": preset, "samples": 8, "blur": True, "ms": ms, "psnr": psnr}
        return {**e, "incumbent": True} if incumbent else e

    def pick(*entries: dict) -> str:
        table = {"size": 256, "classes": {"software": {"renderer": "llvmpipe", "entries": [base, *entries]}}}
        monkeypatch.setattr(auto, "load_table", lambda: table)
        return auto.default_choice("llvmpipe").preset

    budget = auto.DEFAULT_COST_FACTOR * base["ms"]  # 30 ms
    assert pick(entry("medium", 25.0, 35.0, True), entry("high", 28.0, 37.0)) == "medium"  # 28 > 0.9 x 30
    assert pick(entry("medium", 25.0, 35.0, True), entry("high", 26.5, 37.0)) == "high"  # 26.5 < 27
    assert pick(entry("medium", 25.0, 35.0), entry("high", 32.5, 37.0, True)) == "high"  # 32.5 < 1.1 x 30
    assert pick(entry("medium", 25.0, 35.0), entry("high", 33.5, 37.0, True)) == "medium"  # 33.5 > 33
    assert budget == 30.0


def test_default_in_planning_and_through_the_api(client) -> None:
    from service.request.plan import plan
    from service.request.resolve import Resolved
    from service.scene.samples import get_sample
    from service.settings import Settings

    s = get_sample("crease")
    c = auto.default_choice("llvmpipe", True, ("full", "half"))  # half resolution at any size
    for given, samples in (
        ({}, c.samples),
        ({"quality": "high"}, METHODS[c.method].presets["high"]),
        ({"samples": 8}, 8),
    ):
        p = RenderParams.model_validate({"sample": "crease", "width": 32, "height": 32, **given})
        (job,) = plan(p, Resolved(s.geometry, s, 0.0), Settings(_env_file=None), renderer="llvmpipe")
        assert (job.method, job.samples, job.note) == (c.method, samples, c.note), given
    r = client.post("/v1/render", data={"params": json.dumps({"sample": "crease", "width": 48, "height": 48})})
    assert r.status_code == 200, r.text
    meta = r.json()["meta"]
    d = auto.default_choice(meta["renderer"], True, ("full", "half"))
    assert (meta["method"], meta["samples"]) == (d.method, d.samples) and meta["note"] == d.note
    assert meta["ao_resolution"] == ("half" if d.ao_scale < 1 else "full")
    # every method stays available by name
    for name in METHODS:
        params = {"sample": "crease", "width": 24, "height": 24, "method": name}
        if name == "reference":
            params["samples"] = 8
        r = client.post("/v1/render", data={"params": json.dumps(params)})
        assert r.status_code == 200 and r.json()["meta"]["method"] == name, (name, r.text)


# Held-out views for the live check of `auto`: procedural ones always (measured 22.5 and 33.3 dB for the
# targets 20 and 30), and a set with two real scans of ../shared/meshes when they are there (22.2 and 31.7 dB).
AUTO_VIEWS = {
    "procedural": ("cornell/front", "stairs/side", "room-corner/corner", "floating-box/front"),
    "with-scans": ("cornell/front", "stanford-bunny/front", "stairs/side", "teapot/side"),
}


@pytest.mark.parametrize("views", list(AUTO_VIEWS))
def test_auto_pick_meets_its_target_when_measured(pipeline, views: str) -> None:
    """The table's promise, checked live: the pick for a target reaches it on held-out views at 128x128
    (within 2 dB: the table is measured at 256x256, where the same radius covers more pixels; the picks, in
    the table of this writing, hemisphere/low and rtao/low)."""
    from tests.gl.test_accuracy import _scored

    for target in (20.0, 30.0):
        c = auto.choose(target, pipeline.renderer)
        mses = [_scored(pipeline, name, c.method, samples=c.samples)["mse"] for name in AUTO_VIEWS[views]]
        psnr = 10 * np.log10(1 / np.mean(mses))
        assert psnr >= target - 2.0, (c, psnr)


def test_every_tuned_parameter_reaches_a_uniform(pipeline) -> None:
    """A parameter the shader does not read is an error at start-up, and a misspelt one in a job too: the
    compiler drops unused uniforms, so neither would otherwise do anything or say anything."""
    from service.render.pipeline import RenderError, check_method_uniforms

    check_method_uniforms(pipeline._ao_progs)  # the shipped methods pass (the pipeline checked at start-up)
    import dataclasses

    real = METHODS["hbao"]
    try:
        METHODS["hbao"] = dataclasses.replace(real, params={**real.params, "radius_scal": 1.0})
        with pytest.raises(RenderError, match="radius_scal"):
            check_method_uniforms(pipeline._ao_progs)
    finally:
        METHODS["hbao"] = real
    g = combine([box((1, 1, 1), (0, 0, 0))], "uniform-check")
    cam = make_camera(g, (2, 2, 2), (0, 0, 0), width=16, height=16)
    with pytest.raises(RenderError, match="thicknes"):
        render(pipeline, g, cam, "gtao", thicknes=0.5)


def test_default_may_take_a_half_resolution_entry_where_the_request_allows_it() -> None:
    """With half-resolution entries allowed, the default is the best of both within the same budget (the
    old default at full resolution); planning applies it to every output, projection and size (method
    "auto" from the chart's size on); an ao_resolution the request names is kept."""
    from service.request.plan import plan
    from service.request.resolve import Resolved
    from service.scene.samples import get_sample
    from service.settings import Settings

    both = ("full", "half")
    entries = _entries(True, both)
    base = next(e for e in _entries(True) if (e["method"], e["preset"]) == auto.DEFAULT_BASELINE)
    budget = auto.DEFAULT_COST_FACTOR * base["ms"]
    c = auto.default_choice("llvmpipe", True, both)
    assert c.ms <= budget * (1 + auto.DEFAULT_COST_BAND)
    assert all(e["psnr"] <= c.psnr for e in entries if e["ms"] <= _limit(e, budget))
    assert c.psnr >= auto.default_choice("llvmpipe", True).psnr
    assert ("at half resolution" in c.note) == (c.ao_scale == 0.5)

    s = get_sample("crease")
    size = auto.chart_size()

    def job_for(**given):
        p = RenderParams.model_validate({"sample": "crease", "width": size, "height": size, **given})
        (job,) = plan(p, Resolved(s.geometry, s, 0.0), Settings(_env_file=None), renderer="llvmpipe")
        return job

    assert (job_for().method, job_for().ao_scale) == (c.method, c.ao_scale)
    full = auto.default_choice("llvmpipe", True)
    job = job_for(ao_resolution="full")
    assert (job.method, job.samples, job.ao_scale) == (full.method, full.samples, 1.0)
    ortho = {"eye": [2, 2, 2], "target": [0, 0, 0], "projection": "orthographic", "ortho_height": 2.0}
    for given in (
        {"formats": {"ao": "png16"}},
        {"formats": {"ao": "exr"}},
        {"camera": ortho},
        {"outputs": ["ao", "bent_normal"]},
        {"width": size // 4, "height": size // 4},  # below the chart's size half still beats full's choice
    ):
        job = job_for(**given)  # float AO, orthographic views, bent normals, small images: as 8-bit AO is
        assert (job.method, job.samples, job.ao_scale) == (c.method, c.samples, c.ao_scale), given
    assert job_for(ao_resolution="half").ao_scale == 0.5
    assert job_for(method="gtao").ao_scale == 1.0  # a named method: full unless half is asked for
    # "auto" meets a target PSNR as the chart measured it: half resolution only from the chart's size on
    assert job_for(method="auto", width=size // 2, height=size // 2).ao_scale == 1.0


def test_a_new_chart_marks_the_defaults_it_replaces(monkeypatch) -> None:
    """bench.accuracy.mark_incumbents: the entries of a new table that the table in use gives as defaults
    (blur on or off, half resolution allowed or not) are marked, and only they; a class the table in use
    does not measure marks nothing."""
    import copy

    from bench.accuracy import DEFAULT_CASES, mark_incumbents

    new = copy.deepcopy(auto.load_table())
    for e in new["classes"]["software"]["entries"]:
        e.pop("incumbent", None)
    mark_incumbents(new, "software", "llvmpipe")
    marked = {
        (e["method"], e["preset"], e.get("resolution", "full"), e["blur"])
        for e in new["classes"]["software"]["entries"]
        if e.get("incumbent")
    }
    chosen = set()
    for blur, res in DEFAULT_CASES:
        c = auto.default_choice("llvmpipe", blur, res)
        chosen.add((c.method, c.preset, "half" if c.ao_scale < 1 else "full", blur))
    assert marked == chosen and len(marked) >= 2
    gpu = {"classes": {"gpu": copy.deepcopy(new["classes"]["software"])}}
    for e in gpu["classes"]["gpu"]["entries"]:
        e.pop("incumbent", None)
    mark_incumbents(gpu, "gpu", "NVIDIA H100")
    assert not any(e.get("incumbent") for e in gpu["classes"]["gpu"]["entries"])


def test_past_the_screen_reach_the_chart_chooses_among_the_ray_traced_entries() -> None:
    """A radius spanning more of the view than the chart's views (auto.SCREEN_REACH): the default and auto
    choose rtao, at the cheapest where none is within the budget, and say why; within the reach nothing
    changes."""
    for res in (("full",), ("full", "half")):
        inside = auto.default_choice("llvmpipe", True, res, reach=auto.SCREEN_REACH)
        assert inside == auto.default_choice("llvmpipe", True, res)
        past = auto.default_choice("llvmpipe", True, res, reach=auto.SCREEN_REACH + 0.01)
        traced = [e for e in _entries(True, res) if e["method"] in auto.RAY_TRACED]
        assert past.method in auto.RAY_TRACED and "chosen among the ray-traced entries" in past.note
        base = next(e for e in _entries(True) if (e["method"], e["preset"]) == auto.DEFAULT_BASELINE)
        affordable = [e for e in traced if e["ms"] <= _limit(e, auto.DEFAULT_COST_FACTOR * base["ms"])]
        if affordable:
            assert past.psnr == max(e["psnr"] for e in affordable)
        else:
            assert past.ms == min(e["ms"] for e in traced) and "the cheapest ray-traced entry" in past.note
    for target in (20.0, 30.0):
        c = auto.choose(target, "llvmpipe", reach=1.0)
        assert c.method in auto.RAY_TRACED and "spans 1.00 of the view" in c.note
        assert auto.choose(target, "llvmpipe", reach=0.5) == auto.choose(target, "llvmpipe")


def test_a_wide_radius_in_planning() -> None:
    """Planning measures each view's reach: the built-in cornell box with a radius of 3 (0.89 of the view)
    gets rtao when no method is named (at full resolution, where the default is a screen-space method), and
    a named screen-space method keeps its name with a note."""
    from service.request.plan import plan
    from service.request.resolve import Resolved
    from service.scene.samples import get_sample
    from service.scene.views import radius_reach
    from service.settings import Settings

    s = get_sample("cornell-box")

    def job_for(**given):
        full = {"sample": "cornell-box", "width": 64, "height": 64, "ao_resolution": "full"}
        p = RenderParams.model_validate({**full, **given})
        (job,) = plan(p, Resolved(s.geometry, s, 0.0), Settings(_env_file=None), renderer="llvmpipe")
        return job

    assert radius_reach(job_for().camera, s.geometry, s.radius) < auto.SCREEN_REACH
    assert job_for().method == auto.default_choice("llvmpipe").method != "rtao"
    wide = job_for(radius=3.0)
    assert radius_reach(wide.camera, s.geometry, 3.0) == pytest.approx(0.89, abs=0.01)
    assert wide.method == "rtao" and "spans 0.89 of the view" in wide.note
    named = job_for(radius=3.0, method="gtao")
    assert named.method == "gtao" and named.note == auto.reach_note(radius_reach(named.camera, s.geometry, 3.0))
    assert job_for(radius=3.0, method="rtao").note is None
    assert job_for(method="gtao").note is None


def test_the_chart_views_lie_within_the_screen_reach() -> None:
    """SCREEN_REACH is where the chart stops measuring: every view of it (those here) spans less."""
    from bench.harness import camera_for
    from bench.scenes import bench_views
    from service.scene.views import radius_reach

    reaches = [
        radius_reach(camera_for(bv, auto.chart_size()), bv.scene.geometry, bv.scene.radius) for bv in bench_views()
    ]
    assert len(reaches) >= 20 and max(reaches) <= auto.SCREEN_REACH
    assert max(reaches) >= 0.8 * auto.SCREEN_REACH  # and the limit is not far past the widest


@pytest.mark.parametrize(("view", "scale"), [("cornell/front", 4.0), ("sphere-floor/low", 2.0)])
def test_past_the_screen_reach_rtao_keeps_its_accuracy_and_screen_space_does_not(
    pipeline, view: str, scale: float
) -> None:
    """Why the chart turns to the ray tracer past SCREEN_REACH, at 128² with the view's radius scaled to reach
    about 0.6 (measured: cornell 0.63, hemisphere/high 9.1 dB, rtao/low 32.2; sphere on a floor 0.60, 16.1
    and 36.8 dB): rtao stays above 30 dB, the one-layer default for small images falls 10 dB or more below it."""
    import dataclasses

    from bench import reference_cache
    from bench.harness import ao_of, eval_mask, job_for
    from bench.harness import metrics as score
    from bench.scenes import bench_views
    from service.scene.views import radius_reach

    (bv,) = [b for b in bench_views() if b.name == view]
    radius = bv.scene.radius * scale
    small = auto.default_choice(pipeline.renderer)
    out = {}
    for method, samples in ((small.method, small.samples), ("rtao", 4)):
        job = dataclasses.replace(job_for(bv, 128, method, samples=samples), radius=radius)
        ref = reference_cache.reference(bv.scene.geometry, job.camera, radius, 128)
        res = pipeline.render(job)
        out[method] = score(ao_of(res), ref["ao"], eval_mask(res.gbuffer, ref, job.camera))["psnr"]
    assert radius_reach(job.camera, bv.scene.geometry, radius) > auto.SCREEN_REACH
    assert small.method not in auto.RAY_TRACED
    assert out["rtao"] >= 30.0 and out[small.method] <= out["rtao"] - 10.0, out
