"""Throughput and latency under real load, against real `ssao-service serve` processes on loopback.

    python -m bench.load            # ~9 minutes; prints Markdown tables, writes bench/load_results.json,
                                    # bench/limits_results.json (bench.limits) and docs/performance.md
    python -m bench.load --quick    # shorter cells, fewer configurations

Every cell is a bounded closed loop: C client threads render 512x512 views of the bunny for a fixed time,
then stop by themselves. Cached: the mesh is uploaded once and named by id; uncached: every request uploads.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import threading
import time
from pathlib import Path
from typing import Any

import httpx

from bench import limits, png_levels
from bench.harness.server import ServerProcess
from service.settings import Settings, available_cpus

ROOT = Path(__file__).resolve().parents[1]
BUNNY = ROOT.parent / "shared" / "meshes" / "stanford-bunny.obj"
CAMERA = {"eye": [0.22, 0.2, 0.3], "target": [-0.017, 0.11, 0.0], "fov_y_deg": 40}
VIEW = {"width": 512, "height": 512, "camera": CAMERA}


def _percentile(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    xs = sorted(xs)
    k = min(len(xs) - 1, max(0, round(q / 100 * (len(xs) - 1))))
    return xs[k]


def run_cell(
    url: str,
    clients: int,
    seconds: float,
    cached: bool,
    mesh: bytes,
    server: ServerProcess | None = None,
    view: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """``clients`` threads rendering ``view`` (VIEW unless given) for ``seconds``; with ``server``, also the CPU
    each render cost the server process and its workers (the renders/s a machine can give is its cores over
    their sum)."""
    view = VIEW if view is None else view
    mesh_id = None
    if cached:
        mesh_id = httpx.post(url + "/v1/meshes", files={"mesh": ("bunny.obj", mesh)}, timeout=120).json()["mesh_id"]
        httpx.post(url + "/v1/render", data={"params": json.dumps({**view, "mesh_id": mesh_id})}, timeout=120)
    latencies: list[float] = []
    statuses: dict[int, int] = {}
    lock = threading.Lock()
    end = time.monotonic() + seconds

    def loop() -> None:
        with httpx.Client(base_url=url, timeout=120) as http:
            while time.monotonic() < end:
                t0 = time.perf_counter()
                if cached:
                    r = http.post("/v1/render/ao.png", data={"params": json.dumps({**view, "mesh_id": mesh_id})})
                else:
                    r = http.post(
                        "/v1/render/ao.png", data={"params": json.dumps(view)}, files={"mesh": ("bunny.obj", mesh)}
                    )
                dt = time.perf_counter() - t0
                with lock:
                    statuses[r.status_code] = statuses.get(r.status_code, 0) + 1
                    if r.status_code == 200:
                        latencies.append(dt)

    cpu0 = server.cpu_seconds() if server is not None else None
    t0 = time.monotonic()
    threads = [threading.Thread(target=loop) for _ in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.monotonic() - t0
    cpu: dict[str, float] = {}
    if server is not None and cpu0 is not None and latencies:
        cpu1 = server.cpu_seconds()
        cpu = {
            "cpu_ms_server": 1000 * (cpu1[0] - cpu0[0]) / len(latencies),
            "cpu_ms_workers": 1000 * (cpu1[1] - cpu0[1]) / len(latencies),
        }
    return {
        **cpu,
        "clients": clients,
        "cached": cached,
        "renders": len(latencies),
        "renders_per_s": len(latencies) / wall,
        "p50_ms": _percentile(latencies, 50) * 1000,
        "p95_ms": _percentile(latencies, 95) * 1000,
        "p99_ms": _percentile(latencies, 99) * 1000,
        "statuses": statuses,
    }


# The methods by name beside the default (what a request naming none gets): the targets of issue 12 were set
# when the default was the hemisphere; the chart has since made it rtao (docs/accuracy.md).
BY_METHOD = ("default", "hemisphere", "hbao", "gtao", "ssrt", "rtao")


def by_method(url: str, mesh: bytes, server: ServerProcess, seconds: float) -> list[dict[str, Any]]:
    """Each of BY_METHOD on the cached bunny view: one client's latency and 8 clients' renders/s (with the CPU
    a render cost), in turn on one server; ``used``: the method, samples and resolution the service chose."""
    rows = []
    for name in BY_METHOD:
        view = VIEW if name == "default" else {**VIEW, "method": name}
        r = httpx.post(url + "/v1/render/ao.png", data={"params": json.dumps(view)}, files={"mesh": ("b.obj", mesh)})
        r.raise_for_status()
        meta = json.loads(r.headers["x-ssao-meta"])
        half = " at half resolution" if meta.get("ao_resolution") == "half" else ""
        used = f"{r.headers['x-ssao-method']} ({r.headers['x-ssao-samples']}){half}"
        one = run_cell(url, 1, seconds, True, mesh, view=view)
        eight = run_cell(url, 8, seconds, True, mesh, server, view=view)
        rows.append({"method": name, "used": used, "single": one, "saturated": eight})
        print(f"{name} ({used}): 1 client {one['p50_ms']:.0f} ms, 8 clients {eight['renders_per_s']:.1f}/s", flush=True)
    return rows


def orbit_ratio(url: str, mesh: bytes, n: int = 24) -> dict[str, float]:
    """End-to-end time per view: a 24-view orbit of a cached mesh against 24 separate uploads."""
    params = {"width": 512, "height": 512}

    def one_view(http: httpx.Client, i: int) -> str:
        r = http.post(
            "/v1/render",
            data={"params": json.dumps({**params, "orbit": {"n": n, "first": i, "count": 1}})},
            files={"mesh": ("bunny.obj", mesh)},
        )
        r.raise_for_status()
        return r.json()["results"][0]["meta"]["mesh_id"]

    with httpx.Client(base_url=url, timeout=300) as http:
        t0 = time.perf_counter()
        mid = http.post("/v1/meshes", files={"mesh": ("bunny.obj", mesh)}).json()["mesh_id"]
        r = http.post("/v1/render", data={"params": json.dumps({**params, "mesh_id": mid, "orbit": {"n": n}})})
        r.raise_for_status()
        orbit_s = time.perf_counter() - t0
        http.delete(f"/v1/meshes/{mid}")
        # 24 requests each carrying the file: the server's content cache spares all but the first parse.
        t0 = time.perf_counter()
        for i in range(n):
            one_view(http, i)
        uploads_s = time.perf_counter() - t0
        # The same with the cache defeated (deleted after each), as a server without one would behave.
        t0 = time.perf_counter()
        for i in range(n):
            http.delete(f"/v1/meshes/{one_view(http, i)}")
        reparsed_s = time.perf_counter() - t0
    return {
        "views": n,
        "orbit_ms_per_view": orbit_s / n * 1000,
        "uploads_ms_per_view": uploads_s / n * 1000,
        "reparsed_ms_per_view": reparsed_s / n * 1000,
        "ratio_uploads": uploads_s / orbit_s,
        "ratio_reparsed": reparsed_s / orbit_s,
    }


def request_split(url: str, mesh: bytes, requests: int = 20) -> dict[str, Any]:
    """Where a single client's 512² request for all three images goes: end-to-end latency beside the
    worker's stages (meta.timings_ms), medians over ``requests`` after a warm-up; encode's share of both."""
    with httpx.Client(base_url=url, timeout=120) as http:
        mid = http.post("/v1/meshes", files={"mesh": ("bunny.obj", mesh)}).json()["mesh_id"]
        params = json.dumps({**VIEW, "mesh_id": mid, "outputs": ["ao", "normal", "depth"]})
        latencies, stages = [], []
        for i in range(requests + 3):
            t0 = time.perf_counter()
            r = http.post("/v1/render", data={"params": params})
            dt = time.perf_counter() - t0
            r.raise_for_status()
            if i >= 3:
                latencies.append(dt * 1000)
                stages.append(r.json()["meta"]["timings_ms"])
    keys = sorted({k for t in stages for k in t})
    med = {k: statistics.median(t.get(k, 0.0) for t in stages) for k in keys}
    p50 = statistics.median(latencies)
    return {
        "p50_ms": p50,
        "stages_ms": med,
        "worker_ms": sum(med.values()),
        "encode_share_of_request": med.get("encode", 0.0) / p50,
        "encode_share_of_worker": med.get("encode", 0.0) / sum(med.values()),
    }


def dense_scan(rounds: int = 3) -> dict[str, Any]:
    """A dense scan's first requests, each round on a fresh one-worker server: its upload (a binary PLY
    without normals: the server parses it, makes crease normals, looks for solids), its first 512² view by
    id (the worker takes the mesh, uploads it to GL, builds the level the view draws and Embree's BVH) and
    that view again, then a first 256² view (another level) and again. The mesh: the shared bunny
    subdivided twice (1.1M triangles). Medians over the rounds, seconds."""
    import trimesh

    g = trimesh.load(BUNNY, process=False)
    v, f = g.vertices, g.faces
    for _ in range(2):
        v, f = trimesh.remesh.subdivide(v, f)
    data = trimesh.Trimesh(v, f, process=False).export(file_type="ply")
    times: dict[str, list[float]] = {}
    for _ in range(rounds):
        with ServerProcess(workers=1) as srv, httpx.Client(base_url=srv.url, timeout=300) as http:
            t0 = time.perf_counter()
            r = http.post("/v1/meshes", files={"mesh": ("scan.ply", data)})
            r.raise_for_status()
            times.setdefault("upload", []).append(time.perf_counter() - t0)
            for size in (512, 256):
                for when in ("first", "again"):
                    view = {"mesh_id": r.json()["mesh_id"], "width": size, "height": size, "camera": CAMERA}
                    t0 = time.perf_counter()
                    http.post("/v1/render/ao.png", json=view).raise_for_status()
                    times.setdefault(f"{when}_{size}", []).append(time.perf_counter() - t0)
    return {"triangles": len(f), "ply_bytes": len(data), "rounds": rounds} | {
        k: statistics.median(x) for k, x in times.items()
    }


def saturation(url: str, mesh: bytes) -> dict[str, float]:
    """/healthz latency while the pool is saturated, and how fast excess requests get 503."""
    heavy = {"width": 1024, "height": 1024, "samples": 64}
    stop = threading.Event()
    rejected: list[float] = []
    accepted = 0

    def load() -> None:
        nonlocal accepted
        with httpx.Client(base_url=url, timeout=300) as http:
            while not stop.is_set():
                t0 = time.perf_counter()
                r = http.post("/v1/render/ao.png", data={"params": json.dumps(heavy)})
                if r.status_code == 503:
                    rejected.append(time.perf_counter() - t0)
                    time.sleep(0.05)
                else:
                    accepted += 1

    threads = [threading.Thread(target=load) for _ in range(8)]
    for t in threads:
        t.start()
    time.sleep(2)
    health = []
    with httpx.Client(base_url=url, timeout=10) as http:
        for _ in range(50):
            t0 = time.perf_counter()
            http.get("/healthz")
            health.append(time.perf_counter() - t0)
            time.sleep(0.05)
    stop.set()
    for t in threads:
        t.join()
    return {
        "healthz_p50_ms": _percentile(health, 50) * 1000,
        "healthz_p99_ms": _percentile(health, 99) * 1000,
        "healthz_max_ms": max(health) * 1000,
        "rejected": len(rejected),
        "accepted": accepted,
        "reject_p50_ms": _percentile(rejected, 50) * 1000,
        "reject_p99_ms": _percentile(rejected, 99) * 1000,
    }


def machine() -> str:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model or platform.processor()}, {available_cpus()} cores, {platform.python_version()}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--report-only", action="store_true", help="rewrite docs/performance.md from the last results")
    args = ap.parse_args()
    if args.report_only:
        write_report(json.loads((ROOT / "bench" / "load_results.json").read_text()), _limits_results())
        return
    seconds = 4.0 if args.quick else 8.0
    mesh = BUNNY.read_bytes()
    default_workers = Settings(_env_file=None).workers  # the service's own default
    results: dict[str, Any] = {
        "machine": machine(),
        "cores": available_cpus(),
        "seconds_per_cell": seconds,
        "cells": [],
        "lp_threads": [],
    }

    # llvmpipe's own thread count, per worker: which gives the best throughput at 4 clients?
    for workers in sorted({1, 2}):
        for lp in (1, 2, 4) if not args.quick else (1, 2):
            with ServerProcess(workers=workers, queue_size=32, lp_num_threads=lp) as s:
                cell = run_cell(s.url, 4, seconds, True, mesh)
                cell.update(workers=workers, lp_num_threads=lp)
                results["lp_threads"].append(cell)
                print(f"workers={workers} LP_NUM_THREADS={lp}: {cell['renders_per_s']:.2f} renders/s", flush=True)
    best = max(results["lp_threads"], key=lambda c: c["renders_per_s"])
    results["best_lp"] = {"workers": best["workers"], "lp_num_threads": best["lp_num_threads"]}

    pools = sorted({1, 2, default_workers})
    for workers in pools:
        with ServerProcess(workers=workers, queue_size=32) as s:
            for cached in (True, False):
                for clients in (1, 2, 4, 8) if not args.quick else (1, 4):
                    cell = run_cell(s.url, clients, seconds, cached, mesh, s)
                    cell["workers"] = workers
                    results["cells"].append(cell)
                    print(
                        f"workers={workers} cached={cached} clients={clients}: {cell['renders_per_s']:.2f}/s "
                        f"p50 {cell['p50_ms']:.0f} ms p95 {cell['p95_ms']:.0f} ms",
                        flush=True,
                    )
            if workers == default_workers:
                results["orbit"] = orbit_ratio(s.url, mesh)
                print("orbit:", results["orbit"], flush=True)
                results["request_split"] = request_split(s.url, mesh)
                print("request split:", results["request_split"], flush=True)
                results["by_method"] = by_method(s.url, mesh, s, seconds)
    with ServerProcess(workers=default_workers, queue_size=2) as s:
        results["saturation"] = saturation(s.url, mesh)
        print("saturation:", results["saturation"], flush=True)
    results["dense_scan"] = dense_scan(2 if args.quick else 3)
    print("dense scan:", results["dense_scan"], flush=True)

    results["png"] = png_levels.measure()
    out = ROOT / "bench" / "load_results.json"
    out.write_text(json.dumps(results, indent=2) + "\n")
    lim = limits.measure(args.quick)
    limits.RESULTS.write_text(json.dumps(lim, indent=2) + "\n")
    print(tables(results, lim))
    if not args.quick:
        write_report(results, lim)


def _limits_results() -> dict[str, Any] | None:
    return json.loads(limits.RESULTS.read_text()) if limits.RESULTS.is_file() else None


def write_report(results: dict[str, Any], lim: dict[str, Any] | None = None) -> None:
    notes = (ROOT / "docs" / "performance_notes.md").read_text(encoding="utf-8")
    header = (
        "# Performance: throughput, latency, PNG encoding\n\n"
        "Generated by `python -m bench.load` (do not edit by hand; rerun it); the notes at the end are "
        "`docs/performance_notes.md`.\n"
    )
    body = tables(results, lim)
    (ROOT / "docs" / "performance.md").write_text(header + body + "\n\n" + notes, encoding="utf-8")


def targets(r: dict[str, Any], lim: dict[str, Any] | None) -> str:
    """Each stage against its limit and the targets of docs/performance_notes.md, from this run."""
    cached = [c for c in r["cells"] if c["cached"]]
    best = max(cached, key=lambda c: c["renders_per_s"])
    single = [c for c in cached if c["clients"] == 1]
    one = min(single, key=lambda c: c["p50_ms"]) if single else None
    out = ["\n## Against the limits (this run)\n", "| stage | measured | limit or target |", "|---|---|---|"]
    if lim is not None:
        ratios = [x["rtao_ratio"] for x in lim["rays"]]
        out.append(
            f"| rtao rays/s against raw embreex on the same rays | {min(ratios):.2f}-{max(ratios):.2f} "
            f"(pass), {min(x['tracer_ratio'] for x in lim['rays']):.2f}-"
            f"{max(x['tracer_ratio'] for x in lim['rays']):.2f} (tracer) | >= 0.80 |"
        )
        dense = [x for x in lim["triangles"] if x["size"] == 256]
        if dense:
            at_level = ", ".join(f"{x['gbuffer_ms_level'] / x['gbuffer_ms_light']:.1f}x" for x in dense)
            full = ", ".join(f"{x['gbuffer_ms_full'] / x['gbuffer_ms_light']:.1f}x" for x in dense)
            out.append(
                "| G-buffer of a dense mesh at 256², against a light mesh covering the same pixels | "
                f"{at_level} (full mesh: {full}) | <= 3x |"
            )
            worst = min(min(x["dpsnr"].values()) for x in lim["triangles"])
            out.append(f"| AO accuracy the level of detail costs | worst {worst:+.2f} dB | >= -0.2 dB |")
        drawn = [x for x in lim.get("default_lod", []) if x["level"] > 0]
        if drawn:
            ratios = ", ".join(f"{x['ms_lod'] / x['ms_full']:.2f}" for x in drawn)
            worst = min(x["psnr_lod"] - x["psnr_full"] for x in drawn)
            out.append(
                "| the default (rtao) over a level of detail: its frame against the full mesh's, and the AO it "
                f"costs | {ratios}; worst {worst:+.2f} dB | >= -0.2 dB |"
            )
    if "request_split" in r:
        q = r["request_split"]
        out.append(
            f"| encoding's share of a 512² three-image request | {q['encode_share_of_request']:.1%} of "
            f"{q['p50_ms']:.0f} ms end to end ({q['encode_share_of_worker']:.1%} of the worker's "
            f"{q['worker_ms']:.0f} ms) | <= 15% |"
        )
    out.append(
        f"| renders/s at saturation, 512² bunny AO | {best['renders_per_s']:.1f} ({best['workers']} workers, "
        f"{best['clients']} clients) | >= 40 |"
    )
    if "cpu_ms_workers" in best:
        per = best["cpu_ms_server"] + best["cpu_ms_workers"]
        cores = r.get("cores") or available_cpus()
        out.append(
            f"| CPU per render at that saturation: server + workers | {best['cpu_ms_server']:.1f} + "
            f"{best['cpu_ms_workers']:.1f} ms (ceiling {cores} cores / {per:.0f} ms = {1000 * cores / per:.1f} "
            f"renders/s) | 40 renders/s on {cores} cores needs <= {1000 * cores / 40:.0f} ms |"
        )
    if one is not None:
        out.append(f"| a single cached 512² view, p50 end to end | {one['p50_ms']:.0f} ms | <= 30 ms |")
    rows = {m["method"]: m for m in r.get("by_method", [])}
    if "hemisphere" in rows and "default" in rows:
        h, d = rows["hemisphere"], rows["default"]
        out.append(
            "| the same two, by method (the table above): the hemisphere, the default when the targets were set, "
            f"and today's default, {d['used']} | hemisphere {h['saturated']['renders_per_s']:.1f} renders/s, "
            f"{h['single']['p50_ms']:.0f} ms; default {d['saturated']['renders_per_s']:.1f} renders/s, "
            f"{d['single']['p50_ms']:.0f} ms | >= 40, <= 30 ms |"
        )
    return "\n".join(out)


def _statuses(statuses: dict) -> str:
    """HTTP status -> count, as "200: 86, 503: 2" (the results file's JSON keys are strings)."""
    return ", ".join(f"{int(k)}: {v}" for k, v in sorted(statuses.items(), key=lambda kv: int(kv[0])))


def tables(r: dict[str, Any], lim: dict[str, Any] | None = None) -> str:
    out = [
        f"\nMachine: {r['machine']}. Software GL (llvmpipe). {r['seconds_per_cell']:g} s per cell, 512x512 AO PNG "
        "of the Stanford bunny (69k triangles), real `ssao-service serve` processes on loopback.",
        "\n## llvmpipe threads per worker (4 clients, cached mesh)\n",
        "| workers | LP_NUM_THREADS | renders/s | p50 ms |",
        "|---|---|---|---|",
    ]
    out += [
        f"| {c['workers']} | {c['lp_num_threads']} | {c['renders_per_s']:.2f} | {c['p50_ms']:.0f} |"
        for c in r["lp_threads"]
    ]
    b = r["best_lp"]
    out.append(f"\nBest: {b['workers']} worker(s) with LP_NUM_THREADS={b['lp_num_threads']}.")
    out += [
        "\n## Throughput and latency by clients, pool size and caching\n",
        "| workers | mesh | clients | renders/s | p50 ms | p95 ms | p99 ms | statuses |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in r["cells"]:
        mesh = "cached (mesh_id)" if c["cached"] else "uploaded each time"
        out.append(
            f"| {c['workers']} | {mesh} | {c['clients']} | {c['renders_per_s']:.2f} | {c['p50_ms']:.0f} | "
            f"{c['p95_ms']:.0f} | {c['p99_ms']:.0f} | {_statuses(c['statuses'])} |"
        )
    if "orbit" in r:
        o = r["orbit"]
        out += [
            "\n## A 24-view orbit against 24 uploads (end to end, per view)\n",
            "| how | ms per view | ratio to the orbit |",
            "|---|---|---|",
            f"| upload once, one orbit request | {o['orbit_ms_per_view']:.0f} | 1.00 |",
            f"| 24 requests each carrying the file (server's content cache hit) | {o['uploads_ms_per_view']:.0f} | "
            f"{o['ratio_uploads']:.2f} |",
            f"| 24 requests each carrying the file, every one re-parsed | {o['reparsed_ms_per_view']:.0f} | "
            f"{o['ratio_reparsed']:.2f} |",
        ]
    if "by_method" in r:
        out += [
            "\n## By method (cached mesh, the default pool, one after another)\n",
            "| method | what the service ran | 1 client: p50 ms | 8 clients: renders/s | p50 ms | CPU ms a render: "
            "server + workers |",
            "|---|---|---|---|---|---|",
        ]
        for m in r["by_method"]:
            one, sat = m["single"], m["saturated"]
            cpu = f"{sat['cpu_ms_server']:.1f} + {sat['cpu_ms_workers']:.1f}" if "cpu_ms_workers" in sat else "-"
            out.append(
                f"| {m['method']} | {m['used']} | {one['p50_ms']:.0f} | {sat['renders_per_s']:.1f} | "
                f"{sat['p50_ms']:.0f} | {cpu} |"
            )
    s = r["saturation"]
    out += [
        "\n## A saturated pool\n",
        f"8 clients sending 1024² renders to 1 pool with a queue of 2: `/healthz` answered in p50 "
        f"{s['healthz_p50_ms']:.1f} ms, p99 {s['healthz_p99_ms']:.1f} ms, max {s['healthz_max_ms']:.1f} ms; "
        f"{s['rejected']} excess requests got 503 in p50 {s['reject_p50_ms']:.1f} ms, p99 "
        f"{s['reject_p99_ms']:.1f} ms ({s['accepted']} were rendered).",
    ]
    if "request_split" in r:
        q = r["request_split"]
        out += [
            "\n## Where a 512² three-image request goes (1 client, cached mesh, medians)\n",
            f"End to end p50 {q['p50_ms']:.0f} ms; the worker's stages: "
            + ", ".join(f"{k} {v:.1f}" for k, v in q["stages_ms"].items())
            + " ms.",
        ]
    if "dense_scan" in r:
        d = r["dense_scan"]
        out += [
            f"\n## A dense scan's first requests (1 worker, medians of {d['rounds']} fresh servers, seconds)\n",
            f"The shared bunny subdivided twice ({d['triangles']:,} triangles), a {d['ply_bytes'] / 1e6:.0f} MB "
            "binary PLY without normals, the default method (bench/load.py: dense_scan).\n",
            "| upload | first 512² view | again | first 256² view (another level) | again |",
            "|---|---|---|---|---|",
            f"| {d['upload']:.2f} | {d['first_512']:.2f} | {d['again_512']:.2f} | {d['first_256']:.2f} | "
            f"{d['again_256']:.2f} |",
        ]
    if "png" in r:
        out += ["\n## PNG encoding by level (the service's writer and Pillow's)\n", png_levels.table(r["png"])]
    if lim is not None:
        out.append(limits.tables(lim))
    out.append(targets(r, lim))
    return "\n".join(out)


if __name__ == "__main__":
    main()
