"""Speed against accuracy of every AO method, preset and denoiser setting, measured against the ray-traced
reference; writes docs/accuracy.md, docs/speed_vs_accuracy.png and service/render/method_table.json
(what `method: "auto"` and a request that names no method choose from).

    python -m bench.accuracy           # the full run: about 10 minutes on 2 cores, warm reference cache
    python -m bench.accuracy --quick   # fewer views and repeats: a smoke run, writes into /tmp

What it does:
- accuracy at 256x256 (the yardstick of issue 11) on every view of bench/scenes.py: 54 views, TRAINING and
  HELD-OUT reported apart: RMSE, MAE, bias (mean signed error, > 0 = too open), PSNR (peak 1) and SSIM over
  the surface pixels where the GL G-buffer and the primary ray agree, eroded one pixel from silhouettes
  (bench/harness::eval_mask); each view weighs the same (mean MSE over views -> RMSE, PSNR, "pooled");
- time per frame on the GL device: the median of 10 renders after a warm-up, split by pass, averaged over
  TIMING_VIEWS at 256x256; "denoiser off" is the same frames less their blur pass; the reference's time
  likewise but from 3 renders;
- the float G-buffer variant (bench/float_gbuffer.py, RGBA32F) against the packed one, one-layer methods;
- the tuning's cross-validation (bench/tuning_results.json, written by `python -m bench.tune`): how far the
  training score of the chosen parameters and their leave-one-geometry-out held-out score differ;
- method_table.json: per method/preset/denoiser the 256x256 time and the HELD-OUT PSNR/RMSE; and what the
  default (no method named) then chooses.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from bench.harness import REFERENCE_RAYS, Bench, aggregate, ao_of, eval_mask, job_for, metrics, reference_for
from bench.scenes import HELD_OUT, TRAINING, bench_views, require_all_meshes
from service.render import auto
from service.render.methods import METHODS
from service.settings import available_cpus

ROOT = Path(__file__).resolve().parents[1]
SIZE = 256
METHOD_ORDER = ("hemisphere", "hbao", "gtao", "ssrt", "rtao")
SCREEN_SPACE = ("hemisphere", "hbao", "gtao", "ssrt")
FLOAT_METHODS = ("hemisphere", "hbao", "gtao")  # one depth layer, no extra G-buffer targets
TIMING_VIEWS = ["crease/front", "sphere-floor/low", "cornell/front", "stanford-bunny/front"]
PASSES = ("upload", "gbuffer", "back", "gbuffer_readback", "ao", "blur", "readback")
COLOURS = {"hemisphere": "tab:blue", "hbao": "tab:orange", "gtao": "tab:green", "ssrt": "tab:purple", "rtao": "tab:red"}


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


# Half-resolution AO (ao_resolution "half") is charted for the methods whose full-resolution pass is the
# most costly; its entries are labelled "<preset>@half" and what a request that names no method gets may
# take one (service/render/auto.py).
HALF_METHODS = ("ssrt", "rtao")
HALF = "@half"


def configs() -> list[tuple[str, str, int]]:
    full = [(m, preset, n) for m in METHOD_ORDER for preset, n in METHODS[m].presets.items()]
    return full + [(m, preset + HALF, n) for m in HALF_METHODS for preset, n in METHODS[m].presets.items()]


def config_job(bv, size: int, method: str, preset: str, n: int, blur: bool, camera=None):
    job = job_for(bv, size, method, n, blur, camera=camera)
    return dataclasses.replace(job, ao_scale=0.5) if preset.endswith(HALF) else job


def measure_accuracy(bench: Bench, views, log) -> tuple[dict, dict]:
    """rows[(method, preset, blur)][split] = [per-view metrics, with 'view']; floats likewise for the float
    G-buffer (default presets of FLOAT_METHODS, held-out views)."""
    rows: dict = {}
    float_rows: dict = {}
    float_diff: dict = {}
    for i, bv in enumerate(views):
        t0 = time.perf_counter()
        first = job_for(bv, SIZE, "gtao")
        ref = reference_for(bv, first.camera)
        mask = eval_mask(bench.render(first).gbuffer, ref, first.camera)
        for method, preset, n in configs():
            for blur in (False, True):
                job = config_job(bv, SIZE, method, preset, n, blur, camera=first.camera)
                ao = ao_of(bench.render(job))
                row = {**metrics(ao, ref["ao"], mask), "view": bv.name}
                rows.setdefault((method, preset, blur), {}).setdefault(bv.split, []).append(row)
                if method in FLOAT_METHODS and preset == METHODS[method].default_preset and bv.split == HELD_OUT:
                    fao = ao_of(bench.render(job, float_gbuffer=True))
                    float_rows.setdefault((method, blur), []).append(metrics(fao, ref["ao"], mask))
                    float_diff.setdefault((method, blur), []).append(
                        float(np.sqrt(np.mean((fao[mask] - ao[mask]) ** 2)))
                    )
        log(f"  accuracy {i + 1}/{len(views)} {bv.name} ({bv.split}): {time.perf_counter() - t0:.1f} s")
    return rows, {"rows": float_rows, "diff": float_diff}


# The configurations are timed in turn, round by round, and each takes the median of its rounds: run one
# after another (10 frames each), a slow stretch of the machine fell on a few of them, and rtao/high@half
# measured 27.9 ms in one run and 33.4 in the one before, against 28-40 ms interleaved with the old default,
# which moved the default across its 1.5x bound.
TIMING_ROUNDS = 3


def measure_timing(bench: Bench, names: list[str], size: int, repeats: int, log) -> dict:
    """timing[(method, preset)] = mean over the views of each pass's median (and of the frame's): per view
    the median over TIMING_ROUNDS interleaved rounds of the median of repeats / TIMING_ROUNDS frames."""
    per_round = max(1, -(-repeats // TIMING_ROUNDS))
    views = bench_views(names=names)
    runs: dict = {}
    for r in range(TIMING_ROUNDS):
        t0 = time.perf_counter()
        for bv in views:
            for method, preset, n in configs():
                job = config_job(bv, size, method, preset, n, True)
                runs.setdefault(((method, preset), bv.name), []).append(bench.time(job, repeats=per_round))
            for method in FLOAT_METHODS:
                meth = METHODS[method]
                t = bench.time(job_for(bv, size, method, meth.default_samples, True), per_round, float_gbuffer=True)
                runs.setdefault(((method + "+float", meth.default_preset), bv.name), []).append(t)
            if r == 0:  # the reference is slow and only scales the chart
                ref = METHODS["reference"]
                t = bench.time(job_for(bv, size, "reference", ref.default_samples, False), repeats=3)
                runs.setdefault(((ref.name, ref.default_preset), bv.name), []).append(t)
        log(f"  timing {size}² round {r + 1}/{TIMING_ROUNDS}: {time.perf_counter() - t0:.1f} s")
    out: dict = {}
    for (key, _view), rounds in runs.items():
        out.setdefault(key, []).append({p: statistics.median(t.get(p, 0.0) for t in rounds) for p in rounds[0]})
    return {k: {p: statistics.fmean(t.get(p, 0.0) for t in ts) for p in ts[0]} for k, ts in out.items()}


def pareto(points: list[tuple[float, float, str]]) -> list[tuple[float, float, str]]:
    """Points (ms, psnr, label) that no other point beats in both time and PSNR, by time."""
    front, best = [], -np.inf
    for p in sorted(points, key=lambda p: (p[0], -p[1])):
        if p[1] > best:
            front.append(p)
            best = p[1]
    return front


def plot(path: Path, table: list[dict], ref_ms: float, default: auto.Choice) -> list[tuple[float, float, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.5, 5.5), dpi=110)
    points = []
    for method in METHOD_ORDER:
        for blur, res in ((True, "full"), (False, "full"), (True, "half")):
            es = [e for e in table if e["method"] == method and e["blur"] == blur and e["resolution"] == res]
            if not es:
                continue
            ax.plot(
                [e["ms"] for e in es],
                [e["psnr"] for e in es],
                ":" if res == "half" else "-" if blur else "--",
                marker="^" if res == "half" else "o" if blur else "s",
                color=COLOURS[method],
                label=f"{method} ({'half resolution' if res == 'half' else 'denoiser ' + ('on' if blur else 'off')})",
                alpha=1.0 if blur else 0.5,
            )
            for e in es:
                ax.annotate(
                    e["preset"][0] + ("/2" if e["resolution"] == "half" else ""),
                    (e["ms"], e["psnr"]),
                    textcoords="offset points",
                    xytext=(3, 3),
                    fontsize=7,
                    color=COLOURS[method],
                )
                points.append((e["ms"], e["psnr"], f"{method}/{e['preset']}/denoiser {'on' if blur else 'off'}"))
    front = pareto(points)
    ax.plot([p[0] for p in front], [p[1] for p in front], color="black", lw=1.0, zorder=0, label="Pareto front")
    ax.scatter([p[0] for p in front], [p[1] for p in front], s=120, facecolors="none", edgecolors="black")
    base = next(e for e in table if (e["method"], e["label"]) == auto.DEFAULT_BASELINE and e["blur"])
    budget = auto.DEFAULT_COST_FACTOR * base["ms"]
    ax.axvspan(ax.get_xlim()[0], budget, color="gold", alpha=0.12, lw=0)
    ax.scatter([default.ms], [default.psnr], marker="*", s=260, color="gold", edgecolors="black", zorder=5)
    ax.annotate(
        f" default: {default.method}/{default.preset}{' (half resolution)' if default.ao_scale < 1 else ''}",
        (default.ms, default.psnr),
        xytext=(6, -12),
        textcoords="offset points",
        fontsize=8,
    )
    ax.axvline(ref_ms, color="grey", ls=":", lw=1)
    ax.text(ref_ms, ax.get_ylim()[0] + 0.5, " reference", rotation=90, fontsize=7, color="grey", va="bottom")
    ax.set_xscale("log")
    ax.set_xlabel(
        f"ms per frame at {SIZE}x{SIZE} (median of 10; software GL: llvmpipe; rtao/reference on the CPU); "
        f"shaded: <= {auto.DEFAULT_COST_FACTOR:g}x hemisphere",
        fontsize=8,
    )
    ax.set_ylabel("held-out PSNR against the ray-traced reference (dB, pooled)")
    ax.set_title("AO: speed against accuracy (presets l/m/h/u)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return front


def fmt_row(cells: list) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def build_table(rows: dict, t: dict) -> list[dict]:
    table = []
    for method, preset, n in configs():
        for blur in (False, True):
            per = rows[(method, preset, blur)]
            agg = {s: aggregate(per[s]) for s in (TRAINING, HELD_OUT) if per.get(s)}
            worst = min(per[HELD_OUT], key=lambda r: r["psnr"])
            table.append(
                {
                    "method": method,
                    "preset": preset.removesuffix(HALF),
                    "resolution": "half" if preset.endswith(HALF) else "full",
                    "label": preset,
                    "samples": n,
                    "blur": blur,
                    "ms": round(t[(method, preset)]["frame" if blur else "frame_no_blur"], 2),
                    "psnr": round(agg[HELD_OUT]["psnr"], 3),
                    "rmse": round(agg[HELD_OUT]["rmse"], 5),
                    "worst": {"view": worst["view"], "psnr": round(worst["psnr"], 2)},
                    "held_out": agg.get(HELD_OUT),
                    "training": agg.get(TRAINING),
                }
            )
    return table


def per_view_lines(rows: dict) -> list[str]:
    """PSNR of every view at each method's default preset, denoiser on (training views marked)."""
    keys = [(m, METHODS[m].default_preset, True) for m in METHOD_ORDER]
    views = [(r["view"], split) for split in (TRAINING, HELD_OUT) for r in rows[keys[0]][split]]
    out = [fmt_row(["view", "split", *(f"{m} {p}" for m, p, _ in keys)]), fmt_row(["---"] * (len(keys) + 2))]
    for name, split in views:
        cells = []
        for k in keys:
            r = next(r for r in rows[k][split] if r["view"] == name)
            cells.append(f"{r['psnr']:.1f}")
        out.append(fmt_row([name, split, *cells]))
    return out


def tuning_lines() -> list[str]:
    path = ROOT / "bench" / "tuning_results.json"
    results = json.loads(path.read_text()) if path.is_file() else {}
    out = [
        fmt_row(["method", "chosen on", "training PSNR", "cross-validated held-out PSNR", "difference"]),
        fmt_row(["---"] * 5),
    ]
    for m in METHOD_ORDER:
        cv = results.get(m, {}).get("cv")
        if not cv:
            out.append(fmt_row([m, "-", "-", "(not cross-validated: rerun python -m bench.tune)", "-"]))
            continue
        n = len(cv["per_geometry"])
        out.append(
            fmt_row(
                [
                    m,
                    f"{len(results[m]['views'])} views, {n} geometries",
                    f"{cv['train_psnr']:.2f}",
                    f"{cv['held_out_psnr']:.2f}",
                    f"{cv['train_psnr'] - cv['held_out_psnr']:+.2f}",
                ]
            )
        )
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="6 views, 3 repeats; writes to /tmp")
    args = ap.parse_args(argv)
    require_all_meshes()  # published numbers come from the whole scene set
    t_start = time.perf_counter()
    out_docs = Path("/tmp/ssao-accuracy-quick") if args.quick else ROOT / "docs"
    table_path = out_docs / "method_table.json" if args.quick else ROOT / "service/render/method_table.json"
    out_docs.mkdir(parents=True, exist_ok=True)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    bench = Bench()
    renderer = bench.renderer
    hw = auto.hardware_class(renderer)
    views = bench_views()
    repeats, timing_views = 10, TIMING_VIEWS
    if args.quick:
        keep = ("crease/front", "boxes/above", "cornell/front", "teapot/side", "spot/behind", "slats/front")
        views = [v for v in views if v.name in keep]
        repeats, timing_views = 3, TIMING_VIEWS[:1]
    log(f"renderer {renderer} ({hw}); {len(views)} views; reference {REFERENCE_RAYS} rays")
    try:
        rows, floats = measure_accuracy(bench, views, log)
        t = measure_timing(bench, timing_views, SIZE, repeats, log)
    finally:
        bench.release()

    table = build_table(rows, t)
    ref_key = ("reference", METHODS["reference"].default_preset)
    ref_ms = t[ref_key]["frame_no_blur"]
    method_table = {
        "version": 2,
        "generated_by": "python -m bench.accuracy",
        "size": SIZE,
        "metric": f"psnr/rmse: held-out views at {SIZE}x{SIZE} against the ray-traced reference, pooled; ms: "
        f"median frame time (all passes) at {SIZE}x{SIZE} on the renderer named",
        "classes": {
            hw: {
                "renderer": renderer,
                "cpu": cpu_model(),
                "entries": [
                    {k: e[k] for k in ("method", "preset", "resolution", "samples", "blur", "ms", "psnr", "rmse")}
                    for e in table
                ],
            }
        },
    }
    mark_incumbents(method_table, hw, renderer)
    table_path.write_text(json.dumps(method_table, indent=2) + "\n")
    auto.load_table.cache_clear()
    # What a request naming no method gets (half resolution allowed), and with ao_resolution "full".
    saved = auto.load_table
    auto.load_table = lambda: method_table  # type: ignore[assignment]  # the table just measured
    try:
        default = auto.default_choice(renderer, True, ("full", "half"))
        default_full = auto.default_choice(renderer, True)
    finally:
        auto.load_table = saved
    front = plot(out_docs / "speed_vs_accuracy.png", table, ref_ms, default)
    text = report(
        args, table, rows, floats, t, ref_ms, front, (default, default_full), renderer, hw, views, timing_views, repeats
    )
    runtime = time.perf_counter() - t_start
    text = text.replace("{RUNTIME}", f"{runtime / 60:.1f} min")
    if not args.quick:
        notes = ROOT / "docs" / "accuracy_notes.md"
        if notes.is_file():
            text += "\n" + notes.read_text()
    (out_docs / "accuracy.md").write_text(text)
    print(text)
    log(f"wrote {out_docs / 'accuracy.md'}, {out_docs / 'speed_vs_accuracy.png'}, {table_path} in {runtime:.0f} s")


# The requests whose default the chart decides (service/request/plan.py): blur on or off, half resolution
# allowed or not.
DEFAULT_CASES = ((True, ("full", "half")), (True, ("full",)), (False, ("full", "half")), (False, ("full",)))


def mark_incumbents(method_table: dict, hw: str, renderer: str) -> None:
    """Mark "incumbent" the entries of ``method_table`` (class ``hw``) that the table in use (the last chart's)
    gives as the default for each of DEFAULT_CASES: auto.DEFAULT_COST_BAND keeps them unless they have
    clearly left the budget."""
    try:
        if hw not in auto.load_table()["classes"]:  # its defaults would be another class's
            return
        old = [auto.default_choice(renderer, blur, res) for blur, res in DEFAULT_CASES]
    except (OSError, KeyError, StopIteration, ValueError):  # no usable table yet
        return
    chosen = {
        (c.method, c.preset, "half" if c.ao_scale < 1 else "full", blur)
        for c, (blur, _) in zip(old, DEFAULT_CASES, strict=True)
    }
    for e in method_table["classes"][hw]["entries"]:
        if (e["method"], e["preset"], e.get("resolution", "full"), bool(e["blur"])) in chosen:
            e["incumbent"] = True


def report(args, table, rows, floats, t, ref_ms, front, defaults, renderer, hw, views, timing_views, repeats) -> str:
    default, default_full = defaults
    lines: list[str] = []
    add = lines.append
    entry = {(e["method"], e["label"], e["blur"]): e for e in table}
    add("# AO accuracy against the ray-traced reference, and speed\n")
    add(
        "Generated by `python -m bench.accuracy` (do not edit by hand; rerun it). "
        f"This run: {{RUNTIME}}{' (--quick)' if args.quick else ''}.\n"
    )
    add(f"- Machine: {cpu_model()}, {available_cpus()} cores; GL renderer: `{renderer}` ({hw} class).")
    add(
        f"- Reference: `service/render/raytrace.py` (Embree), one primary ray per pixel centre, {REFERENCE_RAYS} "
        "cosine-distributed AO rays, cached in `.cache/reference/`."
    )
    n_train = sum(v.split == TRAINING for v in views)
    add(
        f"- Views: {len(views)} at {SIZE}x{SIZE} ({n_train} training, {len(views) - n_train} held-out; every shared "
        "mesh on a floor from three cameras, the procedural scenes, each at two radii: `bench/scenes.py`). "
        "Parameters were tuned on training views only (`python -m bench.tune`, `bench/tuning_results.json`)."
    )
    add(
        "- Scored pixels: surface pixels where the GL G-buffer and the primary ray agree on the depth, "
        "eroded one pixel from silhouettes. Pooled: each view weighs the same (mean MSE over views -> RMSE, "
        "PSNR with peak 1); bias = mean signed error (> 0: too open)."
    )
    add(
        f"- Time: per view the median of {TIMING_ROUNDS} rounds, every configuration in turn in each, of the "
        f"median of {-(-repeats // TIMING_ROUNDS)} frames after a warm-up, summed over the passes, averaged over "
        f"{len(timing_views)} views ({', '.join(timing_views)}). 'off' = the same frames less their denoiser "
        "pass. rtao and the reference run on the CPU; the rest on the GL device. The machine is shared: "
        "compare times as ratios within this run.\n"
    )
    base = entry[(*auto.DEFAULT_BASELINE, True)]
    add("## What a request gets, and the issue's targets\n")
    add(
        f"- **Default (no `method` given): {default.method}/{default.preset}"
        f"{' at half resolution' if default.ao_scale < 1 else ''}** ({default.samples} samples): "
        f"{default.psnr:.2f} dB pooled held-out at {default.ms:.1f} ms, {default.ms / base['ms']:.2f}x the old "
        f"default {'/'.join(auto.DEFAULT_BASELINE)} ({base['psnr']:.2f} dB, {base['ms']:.1f} ms). `meta.note` "
        "says this. Chosen by `service/render/auto.py::default_choice`: the most accurate entry of the table "
        f"at about {auto.DEFAULT_COST_FACTOR:g}x the old default's time (half-resolution entries unless the "
        'request asks for ao_resolution "full"; for every output and either projection, and at any size: '
        "below the chart's they lose more, still far less than the full-resolution choice, service/request/"
        "plan.py). "
        f"About: the last chart's choice keeps its place up to {1 + auto.DEFAULT_COST_BAND:.2f}x the bound, "
        f"another entry must come in under {1 - auto.DEFAULT_COST_BAND:.2f}x (auto.DEFAULT_COST_BAND), so "
        "that the default does not flip with the machine's noise between runs."
    )
    add(
        '- With ao_resolution "full": '
        f"**{default_full.method}/{default_full.preset}**, {default_full.psnr:.2f} dB at "
        f"{default_full.ms / base['ms']:.2f}x."
    )
    ss = [e for e in table if e["method"] in SCREEN_SPACE and e["blur"]]
    best_ss = max(ss, key=lambda e: e["psnr"])
    add(
        f"- Best screen-space entry: {best_ss['method']}/{best_ss['label']} {best_ss['psnr']:.2f} dB pooled "
        f"held-out (target >= 30), its worst view {best_ss['worst']['view']} {best_ss['worst']['psnr']:.2f} dB "
        f"(target: no view < 25), {best_ss['ms'] / base['ms']:.2f}x the hemisphere's time."
    )
    rt = [e for e in table if e["method"] == "rtao" and e["blur"]]
    met_rt = [e for e in rt if e["ms"] <= 2 * base["ms"] and e["psnr"] >= 36]
    best_rt = max(rt, key=lambda e: e["psnr"])
    low_rt = entry[("rtao", "low", True)]
    add(
        f"- rtao: low ({low_rt['samples']} rays) {low_rt['psnr']:.2f} dB at {low_rt['ms'] / base['ms']:.1f}x the "
        f"hemisphere's time; best {best_rt['label']} {best_rt['psnr']:.2f} dB "
        f"({best_rt['ms'] / base['ms']:.1f}x); target >= 36 dB at <= 2x: "
        + (
            "met by " + ", ".join(f"{e['label']} ({e['psnr']:.2f} dB, {e['ms'] / base['ms']:.2f}x)" for e in met_rt)
            if met_rt
            else "no rtao entry is within 2x at 36 dB"
        )
        + ".\n"
    )
    for split, title in (
        (HELD_OUT, "Held-out views"),
        (TRAINING, "Training views (what the parameters were tuned on)"),
    ):
        add(f"## {title} ({SIZE}x{SIZE}, pooled)\n")
        header = [
            "method",
            "preset",
            "samples",
            "denoiser",
            "ms",
            "PSNR dB",
            "RMSE",
            "MAE",
            "bias",
            "SSIM",
            "worst view",
        ]
        add(fmt_row(header))
        add(fmt_row(["---"] * len(header)))
        for e in table:
            h = e["held_out" if split == HELD_OUT else "training"]
            per = rows[(e["method"], e["label"], e["blur"])][split]
            worst = min(per, key=lambda r: r["psnr"])
            add(
                fmt_row(
                    [
                        e["method"],
                        e["label"],
                        e["samples"],
                        "on" if e["blur"] else "off",
                        f"{e['ms']:.1f}",
                        f"{h['psnr']:.2f}",
                        f"{h['rmse']:.4f}",
                        f"{h['mae']:.4f}",
                        f"{h['bias']:+.4f}",
                        f"{h['ssim']:.3f}",
                        f"{worst['view']} {worst['psnr']:.1f}",
                    ]
                )
            )
        if split == HELD_OUT:
            add(
                fmt_row(
                    [
                        "reference",
                        "medium",
                        METHODS["reference"].default_samples,
                        "off",
                        f"{ref_ms:.1f}",
                        "(truth)",
                        *[""] * 5,
                    ]
                )
            )
        add("")
    add("## Training against held-out: how far the tuning generalises\n")
    add(
        "Cross-validation of the tuning (`bench/tune.py`, leave one geometry out over the training views: "
        "each geometry scored with the parameters best on the others), at the default preset, denoiser on:\n"
    )
    lines.extend(tuning_lines())
    add("")
    add("And the chart's own split, default presets, denoiser on (pooled PSNR dB):\n")
    add(fmt_row(["method", "training", "held-out", "training - held-out"]))
    add(fmt_row(["---"] * 4))
    for m in METHOD_ORDER:
        e = entry[(m, METHODS[m].default_preset, True)]
        add(
            fmt_row(
                [
                    m,
                    f"{e['training']['psnr']:.2f}",
                    f"{e['held_out']['psnr']:.2f}",
                    f"{e['training']['psnr'] - e['held_out']['psnr']:+.2f}",
                ]
            )
        )
    add("")
    add("## Every view at the default presets (PSNR dB, denoiser on)\n")
    lines.extend(per_view_lines(rows))
    add("")
    add(f"## Time per pass (ms, {SIZE}x{SIZE}, denoiser on)\n")
    add(fmt_row(["method", "preset", *PASSES, "frame"]))
    add(fmt_row(["---"] * (len(PASSES) + 3)))
    for (method, preset), tp in t.items():
        if "+float" not in method:
            add(fmt_row([method, preset, *(f"{tp.get(p, 0.0):.1f}" for p in PASSES), f"{tp['frame']:.1f}"]))
    add("")
    add("## Float G-buffer (RGBA32F) against the packed RGBA8 one\n")
    add(
        "Same shaders, default presets of the one-layer methods, held-out views; the float variant (benchmark "
        "only) keeps 32-bit normal x, y and depth where the service packs 8+8+16 bits.\n"
    )
    add(
        fmt_row(
            [
                "method",
                "denoiser",
                "RMSE packed",
                "RMSE float",
                "RMS(float - packed)",
                "G-buffer+AO ms packed",
                "G-buffer+AO ms float",
            ]
        )
    )
    add(fmt_row(["---"] * 7))
    for method in FLOAT_METHODS:
        preset = METHODS[method].default_preset
        for blur in (False, True):
            packed = aggregate(rows[(method, preset, blur)][HELD_OUT])
            flt = aggregate(floats["rows"][(method, blur)])
            diff = statistics.fmean(floats["diff"][(method, blur)])
            tp, tf = t[(method, preset)], t[(method + "+float", preset)]
            add(
                fmt_row(
                    [
                        method,
                        "on" if blur else "off",
                        f"{packed['rmse']:.4f}",
                        f"{flt['rmse']:.4f}",
                        f"{diff:.4f}",
                        f"{tp['gbuffer'] + tp['ao']:.1f}",
                        f"{tf['gbuffer'] + tf['ao']:.1f}",
                    ]
                )
            )
    add("")
    add(f"## Pareto front (held-out PSNR against ms per {SIZE}² frame)\n")
    for ms, ps, label in front:
        add(f"- {label}: {ms:.1f} ms, {ps:.2f} dB")
    add("")
    add("![speed vs accuracy](speed_vs_accuracy.png)\n")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
