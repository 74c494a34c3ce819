"""Bakes: accuracy against high-ray references, seams, speed against MeshLab's CPU per-vertex AO (pymeshlab,
interleaved in one run), render latency while a bake runs, and the pictures of docs/bakes.md.

    python -m bench.bakes                 # everything; rewrites the tables in docs/bakes.md, docs/bakes/*.png
    python -m bench.bakes --skip-latency  # without the two servers

pymeshlab is a bench-only extra (pip install -e ".[bench]"), not a dependency of the service. xatlas atlases
(46 s for the bunny) are kept under .cache/atlas/ (git-ignored) by the mesh's bytes and the texture size.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from PIL import Image

from service.render import bake as bk
from service.render.bake_texture import UvRasterizer
from service.render.raytrace import Tracer, reference_ao
from service.scene import atlas as atlas_module
from service.scene.bake_source import BakeSource, load_bake_source, source_from_arrays
from service.scene.views import default_radius

ROOT = Path(__file__).resolve().parents[1]
MESHES = ROOT.parent / "shared" / "meshes"
DOCS = ROOT / "docs"
PICTURES = DOCS / "bakes"
REFERENCE_RAYS = 2048
BACKGROUND = 0.45  # the pictures' background gray, so a white (open) surface stands out
START, END = "<!-- bench.bakes:start -->", "<!-- bench.bakes:end -->"
ATLAS_CACHE = ROOT / ".cache" / "atlas"


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(10 * np.log10(1.0 / max(np.mean((np.asarray(a, float) - np.asarray(b, float)) ** 2), 1e-12)))


def bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    s = img.shape[0]
    x, y = uv[:, 0] * s - 0.5, (1 - uv[:, 1]) * s - 0.5
    x0, y0 = np.clip(np.floor(x).astype(int), 0, s - 2), np.clip(np.floor(y).astype(int), 0, s - 2)
    fx, fy = np.clip(x - x0, 0, 1), np.clip(y - y0, 0, 1)
    return (
        img[y0, x0] * (1 - fx) * (1 - fy)
        + img[y0, x0 + 1] * fx * (1 - fy)
        + img[y0 + 1, x0] * (1 - fx) * fy
        + img[y0 + 1, x0 + 1] * fx * fy
    )


def bumpy_sphere() -> BakeSource:
    m = trimesh.creation.icosphere(subdivisions=5)
    v = m.vertices
    r = 1.0 + 0.3 * np.sin(6 * v[:, 0]) * np.sin(6 * v[:, 1]) * np.sin(6 * v[:, 2])
    return source_from_arrays(v * r[:, None], m.faces, normals="smooth")


def uv_sphere(n_u: int = 64, n_v: int = 32) -> BakeSource:
    u, v = np.linspace(0, 1, n_u + 1), np.linspace(0, 1, n_v + 1)
    uu, vv = np.meshgrid(u, v)
    th, ph = uu * 2 * np.pi, vv * np.pi
    pos = np.stack([np.sin(ph) * np.cos(th), -np.cos(ph), np.sin(ph) * np.sin(th)], -1).reshape(-1, 3)
    uv = np.stack([uu, vv], -1).reshape(-1, 2) * 0.96 + 0.02
    idx = np.arange((n_u + 1) * (n_v + 1)).reshape(n_v + 1, n_u + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    faces = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return source_from_arrays(pos, faces, corner_uv=uv[faces], normals="smooth")


def shared(name: str) -> BakeSource:
    path = ROOT / "meshes" / name  # shipped with the clone (Spot), else beside it
    if not path.is_file():
        path = MESHES / name
    return load_bake_source(path.read_bytes(), path.name)


def vertex(
    src: BakeSource,
    samples: int,
    radius: float,
    seed: int = 0,
    ground: bool = False,
    prepared: bk.PreparedScenes | None = None,
) -> bk.BakeArrays:
    """A per-vertex bake from the parsed mesh: the Embree scene, the AO points (welding), the rays and the
    per-vertex values; ``prepared`` keeps the first two between calls (the bake worker's cache)."""
    opts = bk.BakeOptions(outputs=("vertex",), samples=samples, radius=radius, seed=seed, ground=ground)
    return bk.bake_arrays(src, opts, None, None, prepared=prepared)


def generate_atlas(vertices: np.ndarray, faces: np.ndarray, size: int) -> tuple[atlas_module.Atlas, bool]:
    """xatlas, or its atlas of these exact vertices, faces and size from an earlier run (.cache/atlas/); and
    whether it came from there."""
    import xatlas

    h = hashlib.sha256(f"{getattr(xatlas, '__version__', '')}:{atlas_module.PADDING_TEXELS}:{size}:".encode())
    for a in (np.ascontiguousarray(vertices, np.float32), np.ascontiguousarray(faces, np.uint32)):
        h.update(a.tobytes())
    path = ATLAS_CACHE / f"{h.hexdigest()}.npz"
    if path.is_file():
        with np.load(path) as z:
            return atlas_module.Atlas(z["corner_uv"], int(z["charts"]), float(z["utilization"])), True
    atlas = atlas_module.generate_atlas(vertices, faces, size)
    ATLAS_CACHE.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
    np.savez(tmp, corner_uv=atlas.corner_uv, charts=atlas.charts, utilization=atlas.utilization)
    os.replace(tmp, path)
    return atlas, False


def texture(
    src: BakeSource, uv: np.ndarray, size: int, raster: UvRasterizer, samples: int = 64, seed: int = 0, **kw: Any
) -> bk.BakeArrays:
    opts = bk.BakeOptions(outputs=("texture",), texture_size=size, samples=samples, seed=seed, **kw)
    return bk.bake_arrays(src, opts, uv, raster.face_map)


# -- accuracy and seams -------------------------------------------------------------------------------------


def seam_error(src: BakeSource, uv: np.ndarray, tex: np.ndarray, tex2: np.ndarray) -> tuple[float, float, int]:
    """Mean |difference| of the texture sampled on both sides of every smooth UV seam (the same 3D edge point
    through each face's UVs), and, as the floor, between two bakes of different seeds at the same points."""
    f = src.faces
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    corner = np.concatenate([np.stack([np.full(len(f), k), np.full(len(f), (k + 1) % 3)], 1) for k in range(3)])
    face = np.tile(np.arange(len(f)), 3)
    _, weld = np.unique(src.vertices.astype(np.float32), axis=0, return_inverse=True)
    we = weld.reshape(-1)[edges]
    key = np.sort(we, axis=1)
    order = np.lexsort(key.T[::-1])
    ks = key[order]
    same = np.all(ks[1:] == ks[:-1], axis=1)
    a, b = order[:-1][same], order[1:][same]
    flip = we[a, 0] != we[b, 0]

    def uv_at(i: np.ndarray, t: float, reverse: np.ndarray | None = None) -> np.ndarray:
        c0, c1 = corner[i, 0], corner[i, 1]
        u0, u1 = uv[face[i], c0], uv[face[i], c1]
        tt = np.full(len(i), t) if reverse is None else np.where(reverse, 1 - t, t)
        return u0 + (u1 - u0) * tt[:, None]

    seam = np.zeros(len(a), bool)
    for t in (0.0, 1.0):
        seam |= np.abs(uv_at(a, t) - uv_at(b, t, flip)).max(axis=1) > 1e-6
    # Seams along a crease (the corner normals differ across it) shade differently on purpose, in renders
    # too: only smooth seams measure the bake.
    for end in (0, 1):
        ca = np.where(end == 0, corner[a, 0], corner[a, 1])
        cb = np.where(
            flip, np.where(end == 0, corner[b, 1], corner[b, 0]), np.where(end == 0, corner[b, 0], corner[b, 1])
        )
        na, nb = src.corner_normals[face[a], ca], src.corner_normals[face[b], cb]
        seam &= (na * nb).sum(axis=1) > np.cos(np.radians(1.0))
    a, b, flip = a[seam], b[seam], flip[seam]
    diffs, floors = [], []
    for t in (0.25, 0.5, 0.75):
        pa, pb = uv_at(a, t), uv_at(b, t, flip)
        diffs.append(np.abs(bilinear(tex, pa) - bilinear(tex, pb)))
        floors.append(np.abs(bilinear(tex, pa) - bilinear(tex2, pa)))
    return float(np.mean(diffs)), float(np.mean(floors)), len(a)


def accuracy(raster: UvRasterizer, atlases: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    cases = [("bumpy sphere (20,480 tris)", bumpy_sphere(), False), ("uv sphere on the ground", uv_sphere(), True)]
    for name, file in (("Spot", "spot.obj"), ("Stanford bunny", "stanford-bunny.obj")):
        if (MESHES / file).is_file() or (ROOT / "meshes" / file).is_file():
            cases.append((name, shared(file), False))
    for name, src, ground in cases:
        r = default_radius(src)
        ref = vertex(src, REFERENCE_RAYS, r, seed=99, ground=ground).vertex_ao
        t0 = time.perf_counter()
        ours = vertex(src, 64, r, ground=ground).vertex_ao
        dt = time.perf_counter() - t0
        used = src.referenced
        row: dict[str, Any] = {
            "mesh": name,
            "vertices": int(used.sum()),
            "vertex_psnr": round(psnr(ours[used], ref[used]), 2),
            "vertex_rmse": round(float(np.sqrt(np.mean((ours[used] - ref[used]) ** 2))), 4),
            "vertex_s": round(dt, 3),
        }
        uv = src.corner_uv if src.corner_uv is not None else atlases.get(name)
        if uv is None:
            t0 = time.perf_counter()
            atlas, row["atlas_cached"] = generate_atlas(src.vertices, src.faces, 1024)
            row["atlas_s"] = round(time.perf_counter() - t0, 2)
            uv = atlases[name] = atlas.corner_uv
        size = 1024
        t0 = time.perf_counter()
        tex = texture(src, uv, size, raster, radius=r, ground=ground)
        row["texture_s"] = round(time.perf_counter() - t0, 2)
        tex2 = texture(src, uv, size, raster, seed=5, radius=r, ground=ground)
        at_uv = bilinear(tex.texture, uv.reshape(-1, 2))
        row["texture_vs_vertex_psnr"] = round(psnr(at_uv, ref[src.faces.reshape(-1)]), 2)
        seam, floor, n = seam_error(src, uv, tex.texture, tex2.texture)
        row.update(seam_diff=round(seam, 4), seed_floor=round(floor, 4), seam_edges=n)
        row["uv"] = "file" if src.corner_uv is not None else "xatlas"
        rows.append(row)
        print(row, flush=True)
        if name.startswith(("Spot", "uv sphere")):
            pictures(name, src, uv, tex.texture, r, ground)
    return rows


# -- speed against MeshLab --------------------------------------------------------------------------------


def meshlab_rays(src: BakeSource, n: int = 64) -> int:
    """The rays MeshLab's filter traces (vcglib's EmbreeAdaptor::computeAmbientOcclusion): from every face's
    barycentre, each of n spherical Fibonacci directions (GenNormal::Fibonacci) with a positive dot product
    with the face normal, unbounded (rtcIntersect1)."""
    i = np.arange(n)
    golden = np.sqrt(5.0) * 0.5 + 0.5
    phi = 2.0 * np.pi * (i / golden - np.floor(i / golden))
    cos_t = 1.0 - (2 * i + 1.0) / n
    sin_t = np.sqrt(np.clip(1 - cos_t * cos_t, 0, 1))
    dirs = np.stack([np.cos(phi) * sin_t, np.sin(phi) * sin_t, cos_t], axis=1)
    p = src.vertices[src.faces]
    fn = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return int(((fn @ dirs.T) > 0).sum())


def speed(raster: UvRasterizer, atlases: dict[str, Any], rounds: int = 15) -> dict[str, Any]:
    """Ours against MeshLab's compute_scalar_ambient_occlusion(rays=64) on the bunny, interleaved round by round
    (the host is shared: load hits every variant alike), medians. Ours starts from the parsed mesh (as
    MeshLab's call starts from its loaded one): cold builds the Embree scene and the AO points (welding) in the
    call, warm has them from an earlier bake of the mesh (bake.PreparedScenes, as the bake worker keeps them);
    "R = diagonal" traces cold rays long enough to leave the mesh's bounding box (no bound in effect)."""
    bunny = MESHES / "stanford-bunny.obj"
    src = shared("stanford-bunny.obj")
    r = default_radius(src)
    out: dict[str, Any] = {"vertices": len(src.vertices), "triangles": src.triangles, "radius": round(r, 5)}
    try:
        import pymeshlab

        ms = pymeshlab.MeshSet()
        ms.load_new_mesh(str(bunny))
    except ImportError:
        ms = None
    prepared = bk.PreparedScenes()
    first = vertex(src, 64, r, prepared=prepared)  # loads the compiled loops, fills the cache
    out["points"] = first.info["vertex_points"]
    out["ours_rays"] = first.info["rays"]
    out["meshlab_rays"] = meshlab_rays(src)
    if ms is not None:
        ms.compute_scalar_ambient_occlusion(rays=64)
    variants = {
        "cold": lambda: vertex(src, 64, r),
        "warm": lambda: vertex(src, 64, r, prepared=prepared),
        "unbounded": lambda: vertex(src, 64, src.diagonal),
    }
    times: dict[str, list[float]] = {k: [] for k in [*variants, "meshlab"]}
    stages: dict[str, list[float]] = {}
    out["load_before"] = [round(x, 2) for x in os.getloadavg()]
    for _ in range(rounds):
        for name, run in variants.items():
            t0 = time.perf_counter()
            got = run()
            times[name].append(time.perf_counter() - t0)
            if name == "cold":
                for k, v in got.timings_ms.items():
                    stages.setdefault(k, []).append(v)
        if ms is not None:
            t0 = time.perf_counter()
            ms.compute_scalar_ambient_occlusion(rays=64)
            times["meshlab"].append(time.perf_counter() - t0)
    out["load_after"] = [round(x, 2) for x in os.getloadavg()]
    for name, ts in times.items():
        out[f"{name}_s"] = [round(x, 3) for x in ts]
        out[f"{name}_median_s"] = round(statistics.median(ts), 3) if ts else None
    out["cold_stages_median_ms"] = {k: round(statistics.median(v), 1) for k, v in stages.items()}
    if ms is not None:
        out["cold_over_meshlab"] = round(
            statistics.median(a / b for a, b in zip(times["cold"], times["meshlab"], strict=True)), 3
        )
        out["warm_over_meshlab"] = round(
            statistics.median(a / b for a, b in zip(times["warm"], times["meshlab"], strict=True)), 3
        )
    uv = atlases.get("Stanford bunny")
    if uv is None:
        t0 = time.perf_counter()
        atlas, out["atlas_cached"] = generate_atlas(src.vertices, src.faces, 1024)
        out["atlas_s"], uv = round(time.perf_counter() - t0, 2), atlas.corner_uv
    t0 = time.perf_counter()
    tex = texture(src, uv, 1024, raster, radius=r)
    out["texture_1024_s"] = round(time.perf_counter() - t0, 2)
    out["texture_timings_ms"] = tex.timings_ms
    out["texels"] = tex.info["texels"]
    print(out, flush=True)
    return out


# -- render latency while a bake runs ------------------------------------------------------------------------


def latency(n: int = 12) -> list[dict[str, Any]]:
    import httpx

    from bench.harness.server import ServerProcess

    spot = (ROOT / "meshes" / "spot.obj").read_bytes()
    rows = []
    for nice in (10, 0):
        with ServerProcess(workers=1, bake_nice=nice) as srv, httpx.Client(base_url=srv.url, timeout=120) as c:
            params = {"params": json.dumps({"width": 256, "height": 256, "method": "gtao"})}

            def renders(c: httpx.Client = c, params: dict[str, str] = params) -> list[float]:
                out = []
                for _ in range(n):
                    t0 = time.perf_counter()
                    c.post("/v1/render", data=params).raise_for_status()
                    out.append(time.perf_counter() - t0)
                return out

            renders()  # warm
            idle = renders()
            bake = {"outputs": ["texture"], "texture_size": 2048, "samples": 128}
            r = c.post("/v1/bakes", files={"mesh": ("spot.obj", spot)}, data={"params": json.dumps(bake)})
            bake_id = r.json()["bake_id"]
            while c.get(f"/v1/bakes/{bake_id}").json()["progress"] < 0.05:
                time.sleep(0.1)
            during = renders()
            still = c.get(f"/v1/bakes/{bake_id}").json()["status"] == "running"
            c.delete(f"/v1/bakes/{bake_id}")
        row = {
            "bake_nice": nice,
            "idle_p50_ms": round(statistics.median(idle) * 1000, 1),
            "during_p50_ms": round(statistics.median(during) * 1000, 1),
            "during_max_ms": round(max(during) * 1000, 1),
            "bake_still_running": still,
        }
        print(row, flush=True)
        rows.append(row)
    return rows


# -- pictures ---------------------------------------------------------------------------------------------


def _rays(eye, target, size: int, fov: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    fwd = target - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0, 1, 0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    t = np.tan(np.radians(fov) / 2)
    ys, xs = np.mgrid[0:size, 0:size]
    x = ((xs + 0.5) / size * 2 - 1) * t
    y = (1 - (ys + 0.5) / size * 2) * t
    d = fwd + x[..., None] * right + y[..., None] * up
    return np.broadcast_to(eye, d.shape).reshape(-1, 3), d.reshape(-1, 3)


def pictures(name: str, src: BakeSource, uv: np.ndarray, tex: np.ndarray, radius: float, ground: bool) -> None:
    """The texture, the mesh ray-cast with it (bilinear, no lighting), and the reference render of the view."""
    PICTURES.mkdir(parents=True, exist_ok=True)
    stem = "spot" if name.startswith("Spot") else "sphere"
    Image.fromarray((np.clip(tex, 0, 1) * 255 + 0.5).astype(np.uint8)).save(PICTURES / f"{stem}_texture.png")
    lo, hi = src.bounds
    centre = (lo + hi) / 2
    eye = centre + np.array([1.0, 0.35, 0.9]) * src.diagonal * 0.75
    if stem == "sphere":
        eye = centre + np.array([3.6, -0.5, 0.0])  # the seam (u = 0) faces the camera, the contact in view
    size = 384
    corners = src.vertices[src.faces].reshape(-1, 3)
    soup = Tracer(corners, np.arange(len(corners)).reshape(-1, 3))
    origins, dirs = _rays(eye, centre, size)
    _, tri, _, pos = soup._first_hit_full(origins, dirs)
    hit = tri >= 0
    img = np.full(size * size, BACKGROUND)
    img[hit] = bilinear(tex, soup.interpolate(uv.reshape(-1, 2), pos[hit], tri[hit]))
    scene = bk.build_tracer(src, radius, ground)
    ref = reference_ao(scene, origins, dirs, radius, rays=256)
    ref_img = np.where(hit, ref["ao"], BACKGROUND)  # the floor (when there is one) stays background
    both = np.concatenate([img.reshape(size, size), ref_img.reshape(size, size)], axis=1)
    Image.fromarray((np.clip(both, 0, 1) * 255 + 0.5).astype(np.uint8)).save(PICTURES / f"{stem}_render.png")
    mask = hit & ref["hit"]
    print(f"{name}: textured view vs reference render {psnr(img[mask], ref['ao'][mask]):.1f} dB", flush=True)


# -- the document -----------------------------------------------------------------------------------------


def tables(acc: list[dict[str, Any]], spd: dict[str, Any], lat: list[dict[str, Any]] | None) -> str:
    lines = [
        f"Per-vertex AO at 64 rays against {REFERENCE_RAYS} rays (another seed); the 1024² texture at 64 rays a "
        "texel, sampled bilinearly at every corner's UV, against the same per-vertex reference; seams: the mean "
        "|difference| of the texture read on both sides of every UV seam edge, beside the same difference "
        "between two bakes of different seeds (the noise floor).",
        "",
        "| mesh | vertices | uv | vertex PSNR | vertex RMSE | texture vs vertex PSNR | seam diff | seed floor | "
        "seam edges | vertex s | texture s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in acc:
        lines.append(
            f"| {r['mesh']} | {r['vertices']} | {r['uv']} | {r['vertex_psnr']} dB | {r['vertex_rmse']} | "
            f"{r['texture_vs_vertex_psnr']} dB | {r['seam_diff']} | {r['seed_floor']} | {r['seam_edges']} | "
            f"{r['vertex_s']} | {r['texture_s']} |"
        )
    bunny = next((r for r in acc if r["mesh"] == "Stanford bunny"), None)
    n = len(spd["cold_s"])
    lines += [
        "",
        f"Speed, Stanford bunny ({spd['vertices']:,} vertices, {spd['triangles']:,} triangles), 64 rays, {n} "
        f"interleaved rounds (load average {spd['load_before'][0]} before, {spd['load_after'][0]} after), "
        "seconds:",
        "",
        "| | what it does | rays | median | rounds |",
        "|---|---|---|---|---|",
    ]

    def row(label: str, what: str, rays: str, key: str) -> None:
        if spd.get(f"{key}_median_s") is not None:
            lines.append(f"| {label} | {what} | {rays} | {spd[f'{key}_median_s']} | {spd[f'{key}_s']} |")

    ours_rays = f"{spd['ours_rays'] / 1e6:.2f} M ({spd['points']:,} points x 64), length R = {spd['radius']}"
    row(
        "ours, cold",
        "from the parsed mesh: Embree scene, AO points (welding), rays, per-vertex values",
        ours_rays,
        "cold",
    )
    row(
        "ours, warm",
        "scene and points kept from an earlier bake of the mesh (the bake worker keeps them)",
        ours_rays,
        "warm",
    )
    row(
        "ours, R = diagonal",
        "cold, rays long enough to leave the bounding box (no bound in effect)",
        f"{spd['ours_rays'] / 1e6:.2f} M, unbounded",
        "unbounded",
    )
    row(
        "MeshLab `compute_scalar_ambient_occlusion(rays=64)`",
        "pymeshlab's call on the loaded mesh: normals, Embree scene, from each face's barycentre the 64 spherical "
        "Fibonacci directions above the face, closest hits, face to vertex quality",
        f"{spd['meshlab_rays'] / 1e6:.2f} M ({spd['triangles']:,} faces x ~32), unbounded",
        "meshlab",
    )
    if spd.get("cold_over_meshlab") is not None:
        lines += [
            "",
            f"Ours / MeshLab, the median of the rounds' ratios: cold {spd['cold_over_meshlab']}, warm "
            f"{spd['warm_over_meshlab']}. Ours cold, median stages (ms): "
            + ", ".join(f"{k} {v}" for k, v in spd["cold_stages_median_ms"].items())
            + ("." if bunny is None else f"; its accuracy at these settings: {bunny['vertex_psnr']} dB (above)."),
        ]
    atlas = bunny if bunny is not None and "atlas_s" in bunny else spd
    lines += [
        "",
        "| | s |",
        "|---|---|",
        f"| ours, 1024² texture ({spd['triangles']} triangles, {spd['texels']} texels) | {spd['texture_1024_s']} |",
    ]
    if "atlas_s" in atlas:
        how = "from this bench's .cache/atlas/" if atlas.get("atlas_cached") else "xatlas"
        lines.append(f"| its atlas ({how}; the bake worker keeps one per mesh and size) | {atlas['atlas_s']} |")
    stages = ", ".join(f"{k} {v / 1000:.2f}" for k, v in spd["texture_timings_ms"].items())
    lines += ["", f"Texture stages (s): {stages}."]
    if lat:
        lines += [
            "",
            "Render latency (256² `gtao`, one render worker) alone and while a 2048² bake of Spot runs:",
            "",
            "| bake worker nice | alone p50 | during p50 | during max | bake still running |",
            "|---|---|---|---|---|",
        ]
        for r in lat:
            lines.append(
                f"| {r['bake_nice']} | {r['idle_p50_ms']} ms | {r['during_p50_ms']} ms | {r['during_max_ms']} ms | "
                f"{r['bake_still_running']} |"
            )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--skip-latency", action="store_true")
    ap.add_argument("--pictures-only", action="store_true", help="only docs/bakes/*.png (Spot and the sphere)")
    args = ap.parse_args()
    from service.render.pipeline import create_context

    ctx = create_context()
    raster = UvRasterizer(ctx)
    if args.pictures_only:
        for name, src, ground in (("Spot", shared("spot.obj"), False), ("uv sphere", uv_sphere(), True)):
            r = default_radius(src)
            tex = texture(src, src.corner_uv, 1024, raster, radius=r, ground=ground).texture
            pictures(name, src, src.corner_uv, tex, r, ground)
        return
    atlases: dict[str, Any] = {}
    acc = accuracy(raster, atlases)
    spd = speed(raster, atlases)
    lat = None if args.skip_latency else latency()
    (DOCS / "bakes_results.json").write_text(json.dumps({"accuracy": acc, "speed": spd, "latency": lat}, indent=1))
    doc = DOCS / "bakes.md"
    text = doc.read_text(encoding="utf-8")
    body = tables(acc, spd, lat)
    if START in text and END in text:
        text = text[: text.index(START) + len(START)] + "\n" + body + "\n" + text[text.index(END) :]
        doc.write_text(text, encoding="utf-8")
    print(body)


if __name__ == "__main__":
    main()
