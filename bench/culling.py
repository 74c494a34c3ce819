"""What culling an open mesh's back faces buys (service/scene/solid.py: caps close its holes; GpuMesh.caps_seen
draws the culled faces too where a cap shows): the G-buffer (and ssrt's two peels) of the Stanford bunny
(five holes in its base) drawn with every face against culled, interleaved in one loop, best and median of
N, with how many of the culled layers a cap showed in.

Then every level of detail of the bunny's LOD views (bench/limits.py's LOD_CASES), every face against culled,
beside the light mesh (the coarsest level) culled as the service draws it: what level / light each level
would give (docs/performance.md's "Triangles against pixels" target: <= 3x).

    python -m bench.culling            # prints both
    python -m bench.culling --quick    # fewer repeats
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
from typing import Any

import numpy as np

from bench import scenes
from bench.harness import Bench, job_for
from service.render.job import MeshData, RenderJob
from service.scene import solid
from service.scene.mesh import load_mesh

# The bunny's bench views (on their ground plane), and one from under its base (the ground hidden so the
# base is in view), where rays do enter the holes.
VIEWS = ("stanford-bunny/front", "stanford-bunny/back", "stanford-bunny/side")
SIZES = (256, 512)


def _below(job: RenderJob) -> RenderJob:
    """The front view's camera moved under the base, looking up at it (no ground in this job's mesh)."""
    from service.scene import camera as cam

    assert job.mesh is not None
    v = job.mesh.vertices
    centre = (v.min(axis=0) + v.max(axis=0)) / 2
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    eye = centre + diag * np.array([0.3, -1.0, 0.5]) / np.linalg.norm([0.3, -1.0, 0.5]) * 1.3
    c = job.camera
    pose = cam.look_at(eye, centre, (0.0, 0.0, 1.0))
    camera = cam.build_camera(
        pose, c.width, c.height, cam.intrinsics_from_fov(45.0, c.width, c.height), v, job.mesh.faces
    )
    return dataclasses.replace(job, camera=camera)


def _pair(job: RenderJob) -> dict[str, RenderJob]:
    assert job.mesh is not None
    every = dataclasses.replace(job.mesh, solid=solid.NOT_SOLID, mesh_id=f"{job.mesh_id}:every-face")
    return {"every": dataclasses.replace(job, mesh=every, mesh_id=every.mesh_id), "culled": job}


def measure(bench: Bench, repeats: int) -> list[dict[str, Any]]:
    rows = []
    cases: list[tuple[str, int, str, RenderJob]] = []
    for name in VIEWS:
        bv = next(b for b in scenes.bench_views() if b.name == name)
        for size in SIZES:
            for method in ("hemisphere", "ssrt"):
                cases.append((name, size, method, job_for(bv, size, method)))
    bunny = load_mesh(scenes.mesh_path("stanford-bunny.obj").read_bytes(), "stanford-bunny.obj")
    mesh = MeshData.of(bunny)  # no ground: seen from below
    for size in SIZES:
        for method in ("hemisphere", "ssrt"):
            base = dataclasses.replace(job_for(bv, size, method), mesh=mesh, mesh_id=mesh.mesh_id)
            cases.append(("stanford-bunny/below", size, method, _below(base)))
    for name, size, method, job in cases:
        jobs = _pair(dataclasses.replace(job, outputs=("normal",) if method == "hemisphere" else ("ao",)))
        passes = ("gbuffer",) if method == "hemisphere" else ("gbuffer", "back")
        ms: dict[str, list[float]] = {k: [] for k in jobs}
        for j in jobs.values():
            bench.render(j)  # upload, programs
        gm = bench.pipeline.meshes._gpu[jobs["culled"].mesh_id]
        checks0, redraws0 = gm.cap_checks, gm.caps_shown
        for _ in range(repeats):
            for k, j in jobs.items():
                t = bench.render(j).timings_ms
                ms[k].append(sum(t.get(p, 0.0) for p in passes))
        row = {
            "view": name,
            "size": size,
            "layers": "G-buffer" if method == "hemisphere" else "G-buffer + peels (ssrt)",
            "every_best": min(ms["every"]),
            "every_median": statistics.median(ms["every"]),
            "culled_best": min(ms["culled"]),
            "culled_median": statistics.median(ms["culled"]),
            "cap_checks": (gm.cap_checks - checks0) // repeats,
            "cap_shown": (gm.caps_shown - redraws0) // repeats,
        }
        rows.append(row)
        print(
            f"{name} {size}² {row['layers']}: every face {row['every_best']:.1f} ms "
            f"(median {row['every_median']:.1f}), "
            f"culled {row['culled_best']:.1f} (median {row['culled_median']:.1f}): "
            f"x{row['every_median'] / row['culled_median']:.2f} by medians; caps showed in "
            f"{row['cap_shown']} of {row['cap_checks']} layers",
            flush=True,
        )
    return rows


def levels(bench: Bench, repeats: int) -> list[dict[str, Any]]:
    """Each level's G-buffer (normal only), every face and culled, and the light mesh culled: interleaved,
    best and median of ``repeats``."""
    from bench.limits import LOD_CASES, _level_job, _view
    from service.render import lod

    rows = []
    for name, size in LOD_CASES:
        if not name.startswith("stanford-bunny"):
            continue
        bv = _view(name)
        g = bv.scene.geometry
        lods = lod.MeshLods(g.vertices, g.faces)
        job = dataclasses.replace(job_for(bv, size, "hemisphere"), outputs=("normal",))
        chosen, _ = lod.choose_level(lods, job.camera)
        top = lods.max_level()
        jobs: dict[tuple[int, str], RenderJob] = {}
        for k in range(top + 1):
            culled = _level_job(job, lods, k)
            jobs[k, "culled"] = culled
            if k < top:
                jobs[k, "every"] = _pair(culled)["every"]
        ms: dict[tuple[int, str], list[float]] = {key: [] for key in jobs}
        for j in jobs.values():
            bench.render(j)
        for _ in range(repeats):
            for key, j in jobs.items():
                ms[key].append(bench.render(j).timings_ms["gbuffer"])
        light = statistics.median(ms[top, "culled"])
        for k in range(top):
            row = {
                "view": name,
                "size": size,
                "level": k,
                "chosen": k == chosen,
                "triangles": int(jobs[k, "culled"].mesh.faces.shape[0]) if jobs[k, "culled"].mesh is not None else 0,
                "capped": bool(jobs[k, "culled"].mesh.solid.capped) if jobs[k, "culled"].mesh is not None else False,
                "every_median": statistics.median(ms[k, "every"]),
                "culled_median": statistics.median(ms[k, "culled"]),
                "every_best": min(ms[k, "every"]),
                "culled_best": min(ms[k, "culled"]),
                "light_median": light,
            }
            rows.append(row)
            print(
                f"{name} {size}² level {k}{' (chosen)' if row['chosen'] else ''} ({row['triangles']:,} triangles"
                f"{', capped' if row['capped'] else ''}): every face {row['every_median']:.1f} ms "
                f"(best {row['every_best']:.1f}), culled {row['culled_median']:.1f} (best {row['culled_best']:.1f}); "
                f"light {light:.1f}: level / light {row['every_median'] / light:.1f} -> "
                f"{row['culled_median'] / light:.1f} by medians",
                flush=True,
            )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    bench = Bench()
    measure(bench, 4 if args.quick else 11)
    levels(bench, 4 if args.quick else 11)


if __name__ == "__main__":
    main()
