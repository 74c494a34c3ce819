"""What the surface-aware denoiser (shaders/blur.frag) costs beside the AO pass it follows, and what it
gives: issue 12 asks the blur to cost at most a third of a screen-space AO pass.

    python -m bench.blur_cost                  # blur / ao at 512² and 256² (stanford-bunny/front)
    python -m bench.blur_cost --accuracy       # and each method's pooled PSNR over the bench views, 256²
    python -m bench.blur_cost --rounds 30 --methods hemisphere gtao

Timing: the pipeline's own pass laps (each ends in ctx.finish()), the methods run in turn in each round so
that the machine's load moves them alike; per method the median of each frame's blur / ao (and the best-of
ratio, min blur / min ao, as docs/performance.md's pass table takes it). Levels of detail as a request gets
them. Accuracy: every bench view at 256², default presets, the blur on, against the cached ray-traced
reference on bench/harness's evaluation mask; pooled as bench/accuracy.py pools (mean MSE over views).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
from typing import Any

from bench.harness import Bench, aggregate, ao_of, eval_mask, job_for, metrics, reference_for
from bench.scenes import bench_views

VIEW = "stanford-bunny/front"
SCREEN_SPACE = ("hemisphere", "hbao", "gtao", "ssrt")
SIZES = (512, 256)
ACCURACY_SIZE = 256


def timing(bench: Bench, methods: tuple[str, ...], size: int, rounds: int) -> dict[str, dict[str, float]]:
    """Per method: median ao and blur ms, the median of the per-frame ratios and the best-of ratio."""
    (bv,) = [b for b in bench_views() if b.name == VIEW]
    jobs = {m: dataclasses.replace(job_for(bv, size, m), lod=True) for m in methods}
    for job in jobs.values():
        bench.render(job)  # compile and upload outside the timing
    laps: dict[str, list[tuple[float, float]]] = {m: [] for m in methods}
    for _ in range(rounds):
        for m, job in jobs.items():
            t = bench.render(job).timings_ms
            laps[m].append((t["ao"], t["blur"]))
    out = {}
    for m, runs in laps.items():
        ao = [a for a, _ in runs]
        blur = [b for _, b in runs]
        out[m] = {
            "ao_ms": statistics.median(ao),
            "blur_ms": statistics.median(blur),
            "ratio": statistics.median(b / a for a, b in runs),
            "best_ratio": min(blur) / min(ao),
        }
    return out


def accuracy(bench: Bench, methods: tuple[str, ...], size: int = ACCURACY_SIZE) -> dict[str, dict[str, Any]]:
    """Per method: pooled metrics over all the bench views and over each split."""
    rows: dict[str, dict[str, list[dict[str, float]]]] = {m: {} for m in methods}
    for bv in bench_views():
        first = job_for(bv, size, methods[0])
        ref = reference_for(bv, first.camera)
        mask = eval_mask(bench.render(first).gbuffer, ref, first.camera)
        for m in methods:
            ao = ao_of(bench.render(job_for(bv, size, m, camera=first.camera)))
            row = metrics(ao, ref["ao"], mask)
            for split in ("all", bv.split):
                rows[m].setdefault(split, []).append(row)
    return {m: {split: aggregate(r) for split, r in by.items()} for m, by in rows.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    ap.add_argument("--methods", nargs="+", default=list(SCREEN_SPACE))
    ap.add_argument("--accuracy", action="store_true", help="also the pooled PSNR per method (all bench views)")
    ap.add_argument("--accuracy-only", action="store_true")
    args = ap.parse_args()
    methods = tuple(args.methods)
    bench = Bench()
    print(f"renderer: {bench.renderer}", flush=True)
    if not args.accuracy_only:
        for size in args.sizes:
            print(f"\n{VIEW} {size}², {args.rounds} interleaved rounds")
            print("| method | ao ms (median) | blur ms (median) | blur / ao (median) | blur / ao (best of) |")
            print("|---|---|---|---|---|")
            for m, r in timing(bench, methods, size, args.rounds).items():
                print(f"| {m} | {r['ao_ms']:.1f} | {r['blur_ms']:.1f} | {r['ratio']:.3f} | {r['best_ratio']:.3f} |")
    if args.accuracy or args.accuracy_only:
        print(f"\npooled PSNR over the bench views at {ACCURACY_SIZE}² (blur on, default presets)")
        print("| method | all | training | held-out |")
        print("|---|---|---|---|")
        for m, by in accuracy(bench, methods).items():
            cells = " | ".join(f"{by[s]['psnr']:.3f}" for s in ("all", "training", "held-out") if s in by)
            print(f"| {m} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
