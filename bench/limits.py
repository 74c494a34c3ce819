"""Each stage of a render held against what its engine can do, measured in one run (ratios, not absolutes):

- rays: the rtao pass's rays/s beside raw embreex (``EmbreeScene.run(..., query='OCCLUDED')``, float32,
  the same thread count) tracing the very rays rtao traced;
- triangles: the G-buffer of a dense mesh, full and at the level of detail a view picks (render/lod.py),
  beside the same view of a light mesh covering the same pixels (the mesh's coarsest level, ~2k
  triangles), and what the level costs in AO accuracy against the full mesh;
- passes: every pass of a 512² frame per method, with the encode of its three outputs (the blur against
  the AO pass it smooths, encode's share);

    python -m bench.limits            # prints the tables, writes bench/limits_results.json
    python -m bench.limits --quick    # fewer repeats

`python -m bench.load` runs it too and puts its tables in docs/performance.md. On a shared machine the
absolute numbers move with the load; each ratio compares runs interleaved in one loop, so it holds better.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from bench import reference_cache, scenes
from bench.harness import REFERENCE_RAYS, Bench, ao_of, eval_mask, job_for, metrics, reference_for
from service.render.job import MeshData, RenderJob
from service.scene import solid

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "limits_results.json"

# (scene view, size): the smallest scene (cheapest rays, the hardest case for the ray generation to keep up
# with) and real meshes.
RAY_CASES = [("cornell/front", 256), ("cornell/front", 512), ("stanford-bunny/front", 512), ("fandisk/above", 512)]


def _view(name: str) -> scenes.BenchView:
    (bv,) = [b for b in scenes.bench_views() if b.name == name]
    return bv


def _interleaved(fns: dict[str, Any], repeats: int) -> dict[str, float]:
    """Best-of-``repeats`` wall seconds of each function, the functions run in turn in each round (so that
    the machine's load changes them alike). The minimum, as timeit takes it: on a shared machine every
    other statistic measures the neighbours as much as the code."""
    for f in fns.values():
        f()
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            t0 = time.perf_counter()
            f()
            times[k].append(time.perf_counter() - t0)
    return {k: min(v) for k, v in times.items()}


def _rays_case(bench: Bench, name: str, size: int, repeats: int, pool: ThreadPoolExecutor) -> dict[str, Any]:
    import service.render.raytrace as rt
    from service.render import cpu_methods as cm
    from service.render.methods import METHODS

    job = job_for(_view(name), size, "rtao")
    assert job.mesh is not None
    gbuf = bench.render(job).gbuffer
    tracers = cm.TracerCache(2)
    tracer = tracers.get(job.mesh)
    scene = tracer._scene
    assert scene is not None
    recorded: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    class Recorder:
        def run(self, o: np.ndarray, d: np.ndarray, query: str, dists: np.ndarray) -> np.ndarray:
            recorded.append((o.copy(), d.copy(), dists.copy()))
            return scene.run(o, d, query=query, dists=dists)

    tracer._scene = Recorder()  # type: ignore[assignment]
    cm.rtao(tracers, job, gbuf, job.mesh)
    tracer._scene = scene
    o, d, t = (np.concatenate([r[i] for r in recorded]) for i in range(3))
    n = len(o)
    threads = rt._workers()
    spans = np.array_split(np.arange(n), 4 * threads)  # the tracer's own split: ~4 chunks a thread
    chunks = [(o[s[0] : s[-1] + 1], d[s[0] : s[-1] + 1], t[s[0] : s[-1] + 1]) for s in spans if len(s)]

    # The yardstick is embreex itself, as the issue names it: its own scene of the same triangles, its
    # vectorised run() on the same rays (the service's native path answers ray for ray the same).
    from embreex import mesh_construction, rtcore_scene

    embreex_scene = rtcore_scene.EmbreeScene()
    mesh_construction.TriangleMesh(embreex_scene, tracer.vertices, tracer.faces)

    def raw() -> None:
        list(pool.map(lambda c: embreex_scene.run(c[0], c[1], query="OCCLUDED", dists=c[2]), chunks))

    lift = METHODS["rtao"].params["offset"] * job.radius + job.camera.far / 65535
    mask, points, normals = cm.gbuffer_surface(job, gbuf, lift)

    def traced() -> None:  # the same phased trace as rtao's (cpu_methods.phased_ao): the same rays
        cm.phased_ao(tracer, mask, points, normals, job.radius, job.samples, job.seed)

    best = _interleaved({"raw": raw, "tracer": traced, "rtao": lambda: cm.rtao(tracers, job, gbuf, job.mesh)}, repeats)
    row = {
        "view": name,
        "size": size,
        "triangles": len(job.mesh.faces),
        "rays": n,
        "samples": job.samples,
        "threads": threads,
        "raw_mrays_s": n / best["raw"] / 1e6,
        "tracer_mrays_s": n / best["tracer"] / 1e6,
        "rtao_mrays_s": n / best["rtao"] / 1e6,
        "tracer_ratio": best["raw"] / best["tracer"],
        "rtao_ratio": best["raw"] / best["rtao"],
        "rtao_ms": best["rtao"] * 1000,
    }
    print(
        f"rays {name} {size}²: raw {row['raw_mrays_s']:.1f} Mrays/s, tracer x{row['tracer_ratio']:.2f}, "
        f"rtao pass x{row['rtao_ratio']:.2f}",
        flush=True,
    )
    return row


def rays(bench: Bench, repeats: int) -> list[dict[str, Any]]:
    """rtao's rays/s (the whole CPU pass: G-buffer decode, ray generation, tracing) and the tracer's alone,
    beside raw embreex tracing the same rays on the same number of threads."""
    import service.render.raytrace as rt

    with ThreadPoolExecutor(rt._workers()) as pool:
        return [_rays_case(bench, name, size, repeats, pool) for name, size in RAY_CASES]


LOD_CASES = [
    ("stanford-bunny/front", 256),
    ("stanford-bunny/back", 256),
    ("rocker-arm/above", 256),
    ("stanford-bunny/front", 512),
    ("stanford-bunny/back", 512),
]
LOD_METHODS = ("hemisphere", "gtao")


def _level_job(job: RenderJob, lods: Any, k: int) -> RenderJob:
    if k == 0:
        return job
    lv = lods.level(k)
    # As the service draws a level (render/gpu_mesh.py): its back faces culled when it closes solids.
    faces, closed = (
        solid.find_reordered(lv.vertices, lv.faces)
        if job.mesh is not None and job.mesh.solid.winding
        else (lv.faces, solid.NOT_SOLID)
    )
    mesh = MeshData(f"{job.mesh_id}:lod{k}", lv.vertices, lv.normals, faces, solid=closed)
    return dataclasses.replace(job, mesh=mesh, mesh_id=mesh.mesh_id)


def triangles(bench: Bench, repeats: int) -> list[dict[str, Any]]:
    from service.render import lod

    rows = []
    for name, size in LOD_CASES:
        bv = _view(name)
        g = bv.scene.geometry
        lods = lod.MeshLods(g.vertices, g.faces)
        job = job_for(bv, size, "hemisphere")
        level, ppt = lod.choose_level(lods, job.camera)
        light = lods.max_level()
        gjobs = {k: dataclasses.replace(_level_job(job, lods, k), outputs=("normal",)) for k in {0, level, light}}
        gbuf: dict[int, list[float]] = {k: [] for k in gjobs}
        for _ in range(repeats + 1):
            for k, j in gjobs.items():
                gbuf[k].append(bench.render(j).timings_ms["gbuffer"])
        best = {k: min(v[1:]) for k, v in gbuf.items()}
        ref = reference_for(bv, job.camera)
        mask = eval_mask(bench.render(job).gbuffer, ref, job.camera)
        dpsnr = {}
        for method in LOD_METHODS:
            mj = job_for(bv, size, method)
            full = metrics(ao_of(bench.render(mj)), ref["ao"], mask)["psnr"]
            dpsnr[method] = metrics(ao_of(bench.render(_level_job(mj, lods, level))), ref["ao"], mask)["psnr"] - full
        row = {
            "view": name,
            "size": size,
            "triangles": len(g.faces),
            "pixels_per_triangle": ppt,
            "level": level,
            "level_triangles": gjobs[level].mesh.faces.shape[0] if gjobs[level].mesh is not None else 0,
            "light_triangles": gjobs[light].mesh.faces.shape[0] if gjobs[light].mesh is not None else 0,
            "gbuffer_ms_full": best[0],
            "gbuffer_ms_level": best[level],
            "gbuffer_ms_light": best[light],
            "dpsnr": dpsnr,
        }
        rows.append(row)
        print(
            f"triangles {name} {size}²: level {level}, G-buffer {best[0]:.1f} -> {best[level]:.1f} ms "
            f"(light {best[light]:.1f}), dPSNR {', '.join(f'{m} {d:+.2f}' for m, d in dpsnr.items())}",
            flush=True,
        )
    return rows


# The default method (rtao at half resolution) over a level of detail: the LOD views above, and the bunny
# scene subdivided twice (1.1M triangles, a dense scan's count), which the default otherwise rasterises whole.
DEFAULT_LOD_CASES = [
    ("stanford-bunny/front", 256, 0),
    ("stanford-bunny/back", 256, 0),
    ("rocker-arm/above", 256, 0),
    ("stanford-bunny/front", 256, 2),
    ("stanford-bunny/front", 512, 2),
]


def _subdivided(g: Any, times: int) -> Any:
    import trimesh

    from service.scene.mesh import geometry_from_arrays

    v, f = g.vertices, g.faces
    for _ in range(times):
        v, f = trimesh.remesh.subdivide(v, f)
    return geometry_from_arrays(v, f, normals="smooth", mesh_id=f"{g.mesh_id}:subdivided{times}")


def default_lod(bench: Bench, repeats: int) -> list[dict[str, Any]]:
    """The default (no method named) with ``lod`` auto against off: its frame (sum of the passes; medians of
    N, interleaved), the level drawn, and the AO against the reference on the full mesh's evaluation mask."""
    from service.render import auto

    choice = auto.default_choice(bench.renderer, True, ("full", "half"))
    rows = []
    for name, size, subdivisions in DEFAULT_LOD_CASES:
        bv = _view(name)
        g = bv.scene.geometry if not subdivisions else _subdivided(bv.scene.geometry, subdivisions)
        base = job_for(bv, size, choice.method)
        base = dataclasses.replace(
            base, samples=choice.samples, ao_scale=choice.ao_scale, mesh=MeshData.of(g), mesh_id=g.mesh_id
        )
        jobs = {k: dataclasses.replace(base, lod=k) for k in (False, True)}
        ms: dict[bool, list[float]] = {k: [] for k in jobs}
        results = {k: bench.render(j) for k, j in jobs.items()}  # warm: the level built, the scene traced once
        for _ in range(repeats):
            for k, j in jobs.items():
                ms[k].append(sum(bench.render(j).timings_ms.values()))
        ref = reference_cache.reference(g, base.camera, bv.scene.radius, REFERENCE_RAYS)
        mask = eval_mask(results[False].gbuffer, ref, base.camera)
        psnr = {k: metrics(ao_of(r), ref["ao"], mask)["psnr"] for k, r in results.items()}
        row = {
            "view": name,
            "size": size,
            "triangles": len(g.faces),
            "method": f"{choice.method}/{choice.preset}" + (" at half resolution" if choice.ao_scale < 1 else ""),
            "level": results[True].lod_level,
            "level_triangles": results[True].lod_triangles,
            "ms_full": statistics.median(ms[False]),
            "ms_lod": statistics.median(ms[True]),
            "psnr_full": psnr[False],
            "psnr_lod": psnr[True],
        }
        rows.append(row)
        print(
            f"default lod {name} {size}² ({len(g.faces)} triangles): level {row['level']}, "
            f"{row['ms_full']:.1f} -> {row['ms_lod']:.1f} ms, {psnr[False]:.2f} -> {psnr[True]:.2f} dB",
            flush=True,
        )
    return rows


def default_lod_table(rows: list[dict[str, Any]]) -> str:
    out = [
        "| view | size | triangles | level drawn (triangles) | frame ms: full mesh | with lod | ratio | "
        "PSNR full | with lod | dPSNR |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r['view']} | {r['size']}² | {r['triangles']:,} | {r['level']} ({r['level_triangles']:,}) | "
            f"{r['ms_full']:.1f} | {r['ms_lod']:.1f} | {r['ms_lod'] / r['ms_full']:.2f} | {r['psnr_full']:.2f} | "
            f"{r['psnr_lod']:.2f} | {r['psnr_lod'] - r['psnr_full']:+.2f} |"
        )
    return "\n".join(out)


def triangles_table(rows: list[dict[str, Any]]) -> str:
    out = [
        "| view | size | triangles | px per triangle | level (triangles) | G-buffer ms: full | at the level | "
        "light mesh | level / light | AO dPSNR at the level (" + ", ".join(LOD_METHODS) + ") |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r['view']} | {r['size']}² | {r['triangles']:,} | {r['pixels_per_triangle']:.2f} | {r['level']} "
            f"({r['level_triangles']:,}) | {r['gbuffer_ms_full']:.1f} | {r['gbuffer_ms_level']:.1f} | "
            f"{r['gbuffer_ms_light']:.1f} ({r['light_triangles']:,}) | "
            f"{r['gbuffer_ms_level'] / r['gbuffer_ms_light']:.1f} | "
            + ", ".join(f"{r['dpsnr'][m]:+.2f}" for m in LOD_METHODS)
            + " |"
        )
    return "\n".join(out)


def rays_table(rows: list[dict[str, Any]]) -> str:
    out = [
        "| view | size | triangles | rays | raw embreex Mrays/s | tracer Mrays/s | rtao pass Mrays/s | "
        "tracer / raw | rtao pass / raw |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r['view']} | {r['size']}² | {r['triangles']:,} | {r['rays']:,} | {r['raw_mrays_s']:.1f} | "
            f"{r['tracer_mrays_s']:.1f} | {r['rtao_mrays_s']:.1f} | {r['tracer_ratio']:.2f} | {r['rtao_ratio']:.2f} |"
        )
    return "\n".join(out)


def _traced_min_level() -> int:
    from service.render import lod

    return lod.TRACED_MIN_LEVEL_HALF  # the default's: at half resolution


def _target() -> str:
    from service.render import lod

    return f"{lod.TARGET_PIXELS:g}"


PASS_VIEW = "stanford-bunny/front"


def passes(bench: Bench, repeats: int) -> list[dict[str, Any]]:
    """Each pass of a 512² frame of the bunny, per method at its default preset, all three outputs (level
    of detail as a request gets it), with the worker's encode of the outputs: best of N each."""
    from service.render import images

    rows = []
    bv = _view(PASS_VIEW)
    for method in ("hemisphere", "hbao", "gtao", "rtao"):
        job = dataclasses.replace(job_for(bv, 512, method), outputs=("ao", "normal", "depth"), lod=True)
        runs: dict[str, list[float]] = {}
        for i in range(repeats + 1):
            res = bench.render(job)
            t0 = time.perf_counter()
            images.encode_outputs(res, job.outputs, job.png_compress_level)
            stages = {**res.timings_ms, "encode": (time.perf_counter() - t0) * 1000}
            if i:
                for k, v in stages.items():
                    runs.setdefault(k, []).append(v)
        best = {k: min(v) for k, v in runs.items()}
        rows.append({"method": method, "samples": job.samples, "lod_level": res.lod_level, "ms": best})
        print(f"passes {method}: {best}", flush=True)
    return rows


def passes_table(rows: list[dict[str, Any]]) -> str:
    keys = ["upload", "lod", "gbuffer", "gbuffer_readback", "ao", "blur", "readback", "encode"]
    keys = [k for k in keys if any(k in r["ms"] for r in rows)]
    out = [
        "| method (samples) | " + " | ".join(keys) + " | sum | blur / ao | encode share |",
        "|---|" + "---|" * (len(keys) + 3),
    ]
    for r in rows:
        ms = r["ms"]
        total = sum(ms.values())
        out.append(
            f"| {r['method']} ({r['samples']}) | "
            + " | ".join(f"{ms.get(k, 0.0):.1f}" for k in keys)
            + f" | {total:.1f} | {ms.get('blur', 0.0) / max(ms.get('ao', 1e-9), 1e-9):.2f} | "
            f"{ms.get('encode', 0.0) / total:.1%} |"
        )
    return "\n".join(out)


HALF_VIEWS = ["stanford-bunny/front", "cornell/front", "sphere-floor/low", "crease/front", "stairs/side", "teapot/side"]
HALF_METHODS = ("hemisphere", "gtao")


def half_resolution(bench: Bench, repeats: int, names: list[str] = HALF_VIEWS) -> list[dict[str, Any]]:
    """AO and blur at half resolution and the upsample (ao_resolution "half") against the full-resolution
    frame at 512², per view and method: the AO error against the reference (each view's full-resolution
    evaluation mask) and the frame time, levels of detail as requests get them; best of N, interleaved."""
    rows = []
    for name in names:
        bv = _view(name)
        ref = None
        for method in HALF_METHODS:
            full = dataclasses.replace(job_for(bv, 512, method), lod=True)
            half = dataclasses.replace(full, ao_scale=0.5)
            if ref is None:
                ref = reference_for(bv, full.camera)
                mask = eval_mask(bench.render(full).gbuffer, ref, full.camera)
            psnr = {
                k: metrics(ao_of(bench.render(j)), ref["ao"], mask)["psnr"] for k, j in (("full", full), ("half", half))
            }
            runs: dict[str, list[float]] = {"full": [], "half": []}
            for _ in range(repeats + 1):
                for k, j in (("full", full), ("half", half)):
                    runs[k].append(sum(bench.render(j).timings_ms.values()))
            ms = {k: min(v[1:]) for k, v in runs.items()}
            rows.append({"view": name, "method": method, "psnr": psnr, "frame_ms": ms})
            print(
                f"half {name} {method}: {psnr['half'] - psnr['full']:+.2f} dB, {ms['full']:.0f} -> {ms['half']:.0f} ms"
            )
    return rows


def half_table(rows: list[dict[str, Any]]) -> str:
    out = [
        "| view | method | PSNR full | PSNR half | difference | frame ms full | frame ms half | half / full |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        p, ms = r["psnr"], r["frame_ms"]
        out.append(
            f"| {r['view']} | {r['method']} | {p['full']:.2f} | {p['half']:.2f} | {p['half'] - p['full']:+.2f} | "
            f"{ms['full']:.1f} | {ms['half']:.1f} | {ms['half'] / ms['full']:.2f} |"
        )
    d = [r["psnr"]["half"] - r["psnr"]["full"] for r in rows]
    t = [r["frame_ms"]["half"] / r["frame_ms"]["full"] for r in rows]
    out.append(f"| mean | | | | {np.mean(d):+.2f} | | | {np.mean(t):.2f} |")
    return "\n".join(out)


def measure(quick: bool = False) -> dict[str, Any]:
    bench = Bench()
    try:
        return {
            "rays": rays(bench, 5 if quick else 15),
            "triangles": triangles(bench, 3 if quick else 9),
            "default_lod": default_lod(bench, 3 if quick else 9),
            "passes": passes(bench, 3 if quick else 9),
            "half": half_resolution(bench, 2 if quick else 5, HALF_VIEWS[:2] if quick else HALF_VIEWS),
        }
    finally:
        bench.release()


def tables(r: dict[str, Any]) -> str:
    return "\n".join(
        [
            "\n## Rays against Embree's own rate\n",
            "rtao's CPU pass (G-buffer decode, ray generation, tracing; `tracer` is the ray generation and "
            "tracing alone) beside raw embreex tracing the very same rays, float32, on the same threads, "
            "interleaved in one loop (best of N each). `rays` are those its phased trace traced "
            "(service/render/cpu_methods.py: phased_ao), about half of every pixel's.\n",
            rays_table(r["rays"]),
            "\n## Triangles against pixels: levels of detail\n",
            "The G-buffer pass (best of N runs, interleaved) of a dense mesh in full, at the level the view picks "
            f"(service/render/lod.py: the median face in view covering about {_target()} pixels) and as its "
            "coarsest level (~2k triangles: a light mesh covering the same pixels); the AO error the level "
            "adds against the ray-traced reference, on the full mesh's evaluation mask (negative: worse).\n",
            triangles_table(r["triangles"]),
            "\nThe default (no method named: rtao, traced on the CPU) over a level of detail: it draws the level "
            f"only from level {_traced_min_level()} on, finds its points by primary rays against the full mesh and "
            "guides its denoiser by that surface (service/render/cpu_methods.py: traced_points, traced_guide); "
            "the frame (sum of the passes, medians of N, interleaved) and the AO against the reference on the "
            "full mesh's evaluation mask. The last rows are the bunny scene subdivided twice, as a dense scan.\n",
            default_lod_table(r["default_lod"]) if "default_lod" in r else "(not measured in this run)",
            f"\n## The passes of a 512² frame ({PASS_VIEW}, all three outputs, best of N each, ms)\n",
            passes_table(r["passes"]),
            '\n## Half-resolution AO (ao_resolution "half") at 512²\n',
            "AO and its blur at half resolution and the edge-aware upsample (shaders/upsample.frag) against the "
            "full-resolution frame: the error against the ray-traced reference on the full frame's evaluation "
            "mask, and the frame (sum of the passes; best of N, interleaved).\n",
            half_table(r["half"]),
        ]
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    results = measure(args.quick)
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(tables(results))


if __name__ == "__main__":
    main()
