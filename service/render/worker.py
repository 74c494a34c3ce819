"""The body of a render worker process: one EGL context for its whole life, a Pipeline, a job loop.

Protocol over a duplex multiprocessing Connection (pickled tuples):
  worker -> ("ready", info) once, or ("failed", message) and exit
  pool   -> ("render", RenderJob)   worker -> ("ok", payload) | ("error", kind, message)
  pool   -> ("stats",)              worker -> ("ok", stats)
  pool   -> ("stop",)               worker exits
"""

from __future__ import annotations

import os
import time
import traceback
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from service.render import images
from service.render.job import RenderJob, crop_result


def gl_name_probe(ctx: Any) -> dict[str, int]:
    """GL names a fresh object of each kind would get. Drivers hand out the lowest free name, so a name
    that creeps up across requests means objects were leaked."""
    with ctx:  # current for these calls, as the pipeline makes it for a frame
        tex = ctx.texture((1, 1), 4)
        buf = ctx.buffer(reserve=4)
        rb = ctx.renderbuffer((1, 1))
        fbo = ctx.framebuffer([tex])
        names = {"texture": tex.glo, "buffer": buf.glo, "renderbuffer": rb.glo, "framebuffer": fbo.glo}
        for obj in (fbo, rb, buf, tex):
            obj.release()
    return names


def render_payload(pipeline: Any, job: RenderJob) -> dict[str, Any]:
    result = crop_result(pipeline.render(job), job.crop)
    t0 = time.perf_counter()
    payload: dict[str, Any] = {"timings_ms": dict(result.timings_ms)}
    payload["images"] = images.encode_outputs(result, job.outputs, job.png_compress_level, job.formats)
    payload["timings_ms"]["encode"] = round((time.perf_counter() - t0) * 1000, 3)
    payload["mesh_uploaded"] = result.mesh_uploaded
    ppt = result.pixels_per_triangle
    payload["lod"] = {
        "level": result.lod_level,
        "triangles": result.lod_triangles,
        "pixels_per_triangle": None if ppt != ppt else round(ppt, 3),  # nan: not estimated
    }
    payload["rays_traced"] = result.rays_traced
    # the fraction of surface texels: depth code (B, A) not the background's 65535, one word a texel
    word = np.ascontiguousarray(result.gbuffer).view("<u4")
    payload["coverage"] = float(np.count_nonzero((word >> 16) != 0xFFFF) / word.size)
    return payload


def main(conn: Connection, config: dict[str, Any]) -> None:
    # Mesa otherwise never reuses a freed GL name, which would hide leaks from gl_name_probe (other drivers
    # reuse names anyway; the variable is a Mesa driconf option and does nothing elsewhere).
    os.environ.setdefault("force_gl_names_reuse", "true")
    if config.get("nice"):  # below the server's priority (settings.worker_nice)
        os.nice(int(config["nice"]))
    if config.get("lp_num_threads"):
        os.environ["LP_NUM_THREADS"] = str(config["lp_num_threads"])
    try:
        # Imported here, in the child, so the parent process never loads GL.
        from service.render import raytrace
        from service.render.gpu_mesh import MeshNotCached
        from service.render.renderer import open_renderer

        # The CPU methods trace on this worker's share of the cores, the share llvmpipe gets: GL and
        # Embree never run at once in a worker, and N workers then never oversubscribe the machine.
        raytrace.set_threads(config.get("lp_num_threads"))

        pipeline = open_renderer(mesh_cache_size=int(config.get("mesh_cache", 8)))
        ctx = pipeline.ctx
        info = {
            "pid": os.getpid(),
            "renderer": pipeline.renderer,
            "gl_version": str(ctx.info.get("GL_VERSION", "")),
            "vendor": str(ctx.info.get("GL_VENDOR", "")),
        }
        baseline = gl_name_probe(ctx)
    except Exception as exc:  # a context that cannot be made: say why, and let the pool decide
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", info))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            break  # the pool went away
        kind = msg[0]
        if kind == "stop":
            break
        try:
            if kind == "render":
                job: RenderJob = msg[1]
                conn.send(("ok", render_payload(pipeline, job)))
            elif kind == "stats":
                conn.send(
                    (
                        "ok",
                        {
                            "meshes": pipeline.cached_meshes(),
                            "gl_names": gl_name_probe(ctx),
                            "gl_names_baseline": baseline,
                            **info,
                        },
                    )
                )
            else:
                conn.send(("error", "protocol", f"unknown message {kind!r}"))
        except MeshNotCached as exc:
            conn.send(("error", "mesh_not_cached", str(exc)))
        except Exception as exc:
            conn.send(("error", type(exc).__name__, f"{exc}\n{traceback.format_exc(limit=5)}"))
    pipeline.release()
