"""The stability run: every case in order, the summary and mitigation tables, docs/stability.md."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

from bench import stability as _package
from bench.harness import REFERENCE_RAYS
from bench.stability.bad_geometry import case_bad_geometry
from bench.stability.cameras import case_cameras
from bench.stability.creases import case_creases, case_joints
from bench.stability.depth import case_depth
from bench.stability.discontinuity import case_discontinuity
from bench.stability.grazing import case_grazing
from bench.stability.normals import case_normals
from bench.stability.runner import (
    ORBIT_FRAMES,
    ROOT,
    SIZE,
    Runner,
)
from bench.stability.scale import case_scale
from bench.stability.screen_edge import case_screen_edge
from bench.stability.sections import Section, f4, sgn, table
from bench.stability.temporal import case_temporal, case_temporal_check
from bench.stability.thin import case_thin
from service.render.methods import METHODS

DOC = _package.__doc__


CASES: dict[str, Callable[[Runner, Path | None], Section]] = {
    "creases": case_creases,
    "joints": case_joints,
    "thin": case_thin,
    "discontinuity": case_discontinuity,
    "grazing": case_grazing,
    "screen-edge": case_screen_edge,
    "depth": case_depth,
    "scale": case_scale,
    "normals": case_normals,
    "bad-geometry": case_bad_geometry,
    "cameras": case_cameras,
    "temporal": case_temporal,
}


def _presets() -> str:
    """The methods' default sample counts, as the header names them: "hemisphere 16 samples, ..., rtao 8 rays"."""
    shown = [m for m in METHODS.values() if m.name != "reference"]
    return ", ".join(f"{m.name} {m.default_samples} {'rays' if m.shader is None else 'samples'}" for m in shown)


def summary_lines(sections: list[Section]) -> list[str]:
    rows = []
    for sec in sections:
        for e in sec.summary:
            rows.append(
                [
                    e["case"],
                    e["shot"],
                    e["method"],
                    f4(e["rmse"]),
                    sgn(e["bias"]),
                    f"{e['flicker']:.2f}" if "flicker" in e else "",
                ]
            )
    return table(["case", "shot", "method", "RMSE", "bias", "flicker ratio"], rows)


def mitigation_lines(sections: list[Section]) -> list[str]:
    rows = []
    for sec in sections:
        for e in sec.mitigations:
            gain = e["rmse_off"] - e["rmse_on"]
            cost = "-" if e["ms_off"] is None else f"{e['ms_off']:.1f} -> {e['ms_on']:.1f}"
            rows.append(
                [e["mitigation"], e["where"], e["method"], f4(e["rmse_off"]), f4(e["rmse_on"]), f"{gain:+.4f}", cost]
            )
    return table(["mitigation", "where", "method", "RMSE without", "RMSE with", "gain", "ms without -> with"], rows)


NOTES = ROOT / "docs" / "stability_notes.md"


def previous_summary(path: Path) -> dict[tuple[str, str, str], float]:
    """(case, shot, method) -> RMSE from the summary table of the doc this run replaces (empty if none)."""
    if not path.is_file():
        return {}
    out = {}
    in_summary = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("## "):
            in_summary = line.startswith("## Summary")
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if in_summary and len(cells) >= 4 and cells[0] not in ("case", "---"):
            try:
                out[(cells[0], cells[1], cells[2])] = float(cells[3])
            except ValueError:
                continue
    return out


def change_lines(sections: list[Section], before: dict[tuple[str, str, str], float], compared: str) -> list[str]:
    """Every summary row against the doc this run replaced: better, worse or the same, by RMSE (a change
    counts when it exceeds both 0.002 and 5%: run-to-run noise of the stochastic methods stays below)."""
    rows, counts = [], {"better": 0, "worse": 0, "same": 0, "new": 0}
    for sec in sections:
        for e in sec.summary:
            key = (e["case"], e["shot"], e["method"])
            old = before.get(key)
            if old is None:
                verdict = "new"
            else:
                d = e["rmse"] - old
                verdict = "same" if abs(d) <= max(0.002, 0.05 * old) else ("better" if d < 0 else "worse")
            counts[verdict] += 1
            rows.append([*key, "-" if old is None else f4(old), f4(e["rmse"]), verdict])
    head = [
        f"Each summary row against {compared}: {counts['better']} better, {counts['worse']} worse, "
        f"{counts['same']} the same (within 0.002 and 5%), {counts['new']} new (a method or shot it did not have).\n"
    ]
    return head + table(["case", "shot", "method", "RMSE before", "RMSE now", ""], rows)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=DOC, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="128 px, 128-ray references, 4 orbit frames; into /tmp")
    ap.add_argument("--cases", help=f"comma-separated subset of {','.join(CASES)}")
    ap.add_argument(
        "--compare-with",
        metavar="COMMIT",
        help="compare every row with docs/stability.md as of this git commit (default: the doc this run "
        "replaces); 309f744 is the doc before issue 11",
    )
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    partial = args.quick or bool(args.cases)  # a partial run never overwrites the doc
    if args.compare_with:
        import subprocess
        import tempfile

        shown = subprocess.run(
            ["git", "show", f"{args.compare_with}:docs/stability.md"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        with tempfile.NamedTemporaryFile("w", suffix=".md", delete=False) as tmp:
            tmp.write(shown)
        before = previous_summary(Path(tmp.name))
        Path(tmp.name).unlink()
        compared = f"docs/stability.md of commit {args.compare_with}"
    else:
        before = previous_summary(ROOT / "docs" / "stability.md")
        compared = "the doc this run replaced"
    out = Path("/tmp/ssao-stability-quick") if partial else ROOT / "docs"
    pics = out / "stability"
    pics.mkdir(parents=True, exist_ok=True)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    from bench.harness import Bench

    bench = Bench()
    size, rays, frames_n = (128, 128, 4) if args.quick else (SIZE, REFERENCE_RAYS, ORBIT_FRAMES)
    r = Runner(bench.pipeline, size=size, rays=rays, float_pipeline=bench.float_pipeline)
    names = args.cases.split(",") if args.cases else list(CASES)
    sections: list[Section] = []
    times: dict[str, float] = {}
    check = ""
    try:
        for name in names:
            t0 = time.perf_counter()
            fn = CASES[name]
            sections.append(fn(r, pics) if name != "temporal" else case_temporal(r, pics, frames_n))
            if name == "temporal":
                check = case_temporal_check(r)
            times[name] = time.perf_counter() - t0
            log(f"  {name}: {times[name]:.1f} s")
    finally:
        renderer = bench.renderer
        bench.release()
    runtime = time.perf_counter() - t_start

    lines: list[str] = []
    add = lines.append
    add("# Stability: where the methods fail, measured against the ray-traced truth\n")
    add(
        "Generated by `python -m bench.stability` (do not edit by hand; rerun it). "
        f"This run: {runtime / 60:.1f} min{' (partial)' if partial else ''}; GL renderer `{renderer}`.\n"
    )
    add(
        f"- Every case renders {size}x{size} pixels unless its shot names a size; methods at their default "
        f"preset ({_presets()}) with their denoiser on; `default`: "
        "what a request that names no method gets for the shot (service/render/auto.py: default_choice; here "
        "rtao/high, 16 rays, at half resolution)."
    )
    add(
        f"- Truth: `service/render/raytrace.py` (Embree), a primary ray per pixel centre, {rays} AO rays "
        "(bench/reference_cache.py, cached in `.cache/reference/`)."
    )
    add(
        "- Scored pixels: where the GL G-buffer and the primary ray agree on the depth, one pixel off "
        "silhouettes (bench/harness::eval_mask). RMSE and bias (mean signed error, > 0: too open)."
    )
    add(
        "- Pictures (docs/stability/): one row per method: the method's AO | the reference | the error "
        "(red: too dark, blue: too open, full colour at 0.5; grey: background).\n"
    )
    add("## Summary: one row per case, shot and method\n")
    lines += summary_lines(sections)
    if before:
        add("## Against the previous run\n")
        lines += change_lines(sections, before, compared)
    add("## Mitigations: what each gains (RMSE where it acts) and costs (ms a frame, this machine)\n")
    lines += mitigation_lines(sections)
    for sec in sections:
        add(f"## {sec.title}\n")
        lines += sec.lines
        if sec.case == "temporal" and check:
            add(check + "\n")
        for p in sec.pictures:
            add(f"![{sec.case}](stability/{p})\n")
    add("## Run time per case (s)\n")
    lines += table(list(times), [[f"{t:.1f}" for t in times.values()]])
    text = "\n".join(lines) + "\n"
    if not partial and NOTES.is_file():
        text += "\n" + NOTES.read_text()
    (out / "stability.md").write_text(text)
    print(text)
    log(f"wrote {out / 'stability.md'} and {pics}/ in {runtime:.0f} s")
