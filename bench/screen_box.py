"""What drawing the passes after the G-buffer within the surface's spans saves (service/render/screen_box.py),
against the same passes drawn over the whole frame, interleaved in one process.

    python -m bench.screen_box                 # 512²: bench views (meshes on a floor, two rooms), the bunny alone
    python -m bench.screen_box --size 256 --rounds 6

Per view and method: the share of the frame the spans cover, then the medians of the frame (sum of its pass
laps, each ending in ctx.finish()) and of the passes the spans touch (ao, blur, upsample), without and with
them, rounds alternating so the host's load moves both alike. The images are the same bit for bit either way
(tests/gl/test_screen_box.py), so only time is measured.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics

import numpy as np

from bench.harness import Bench, job_for
from bench.load import BUNNY, CAMERA
from bench.scenes import bench_views
from service.render import screen_box
from service.render.job import MeshData, RenderJob
from service.render.methods import METHODS as METHODS_BY_NAME
from service.render.pipeline import Pipeline
from service.scene import views as views_mod
from service.scene.mesh import load_mesh

VIEWS = (
    "stanford-bunny/front",
    "spot/three-quarter",
    "suzanne/front",
    "teapot/side",
    "rocker-arm/above",
    "fandisk/side",
    "sphere-floor/low",
    "cornell/front",
)
METHODS = ("hemisphere", "gtao", "rtao@half")  # the screen-space pair the chart keeps, and the default
PASSES = ("ao", "blur", "upsample")


def _alone(views: dict, size: int, far: float) -> dict[str, RenderJob]:
    """The bunny with no floor, from bench/load.py's camera (``far`` times as far from its target): what an
    uploaded mesh alone in the frame gets."""
    if not BUNNY.is_file():
        return {}
    g = load_mesh(BUNNY.read_bytes(), BUNNY.name)
    eye, target = np.asarray(CAMERA["eye"]), np.asarray(CAMERA["target"])
    spec = views_mod.CameraSpec.look_at(tuple(target + far * (eye - target)), tuple(target), fov_y_deg=40)
    cam = views_mod.build(spec, g, size, size)
    radius = views["stanford-bunny/front"].scene.radius
    job = RenderJob(g.mesh_id, cam, "hemisphere", 16, radius, True, ("ao",), mesh=MeshData.of(g))
    return {f"bunny alone, load bench's view x{far:g}": job}


def measure(size: int, rounds: int, repeats: int, names: tuple[str, ...] = VIEWS) -> list[dict[str, object]]:
    bench = Bench()
    views = {b.name: b for b in bench_views()}
    alone = {**_alone(views, size, 1.0), **_alone(views, size, 2.0)}
    rows: list[dict[str, object]] = []
    for name in [*names, *alone]:
        for method in METHODS:
            base, _, res = method.partition("@")
            samples = METHODS_BY_NAME[base].presets["high"] if res else METHODS_BY_NAME[base].default_samples
            if name in alone:
                job = dataclasses.replace(alone[name], method=base, samples=samples)
            else:
                job = job_for(views[name], size, base, samples=samples)
            job = dataclasses.replace(job, lod=True, ao_scale=0.5 if res else 1.0)
            first = bench.render(job)  # compile, upload and build levels outside the timing
            spans = screen_box.of_gbuffer(first.gbuffer)
            share = 1.0 if spans is None else sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in spans.rects) / size**2
            laps: dict[bool, list[dict[str, float]]] = {False: [], True: []}
            try:
                for _ in range(rounds):
                    for on in (False, True):
                        Pipeline.screen_boxes = on
                        laps[on] += [bench.render(job).timings_ms for _ in range(repeats)]
            finally:
                Pipeline.screen_boxes = True
            row: dict[str, object] = {"view": name, "method": method, "spans": share}
            for on, runs in laps.items():
                key = "with" if on else "without"
                row[f"frame_{key}"] = statistics.median(sum(r.values()) for r in runs)
                row[f"passes_{key}"] = statistics.median(sum(r.get(p, 0.0) for p in PASSES) for r in runs)
            rows.append(row)
            print(table([row], header=False), flush=True)
    return rows


def table(rows: list[dict[str, object]], header: bool = True) -> str:
    lines = []
    if header:
        lines += [
            "| view | method | spans (of the frame) | ao + blur + upsample ms, whole -> spans | frame ms | ratio |",
            "|---|---|---|---|---|---|",
        ]
    for r in rows:
        fw, fs = float(r["frame_without"]), float(r["frame_with"])  # type: ignore[arg-type]
        lines.append(
            f"| {r['view']} | {r['method']} | {float(r['spans']):.2f} | "  # type: ignore[arg-type]
            f"{float(r['passes_without']):.1f} -> {float(r['passes_with']):.1f} | "  # type: ignore[arg-type]
            f"{fw:.1f} -> {fs:.1f} | {fs / fw:.2f} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--views", nargs="+", default=list(VIEWS))
    args = ap.parse_args()
    rows = measure(args.size, args.rounds, args.repeats, tuple(args.views))
    print()
    print(table(rows))


if __name__ == "__main__":
    main()
