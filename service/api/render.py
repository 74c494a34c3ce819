"""One render request, from validated params to response bodies: resolve the mesh, build the views,
plan jobs, run them on the pool, attach metadata. Knows the pool and the scene, not GL."""

from __future__ import annotations

import asyncio
import base64
import time
from typing import Any

from fastapi import Request, UploadFile
from starlette.concurrency import run_in_threadpool

from service.api.errors import ApiError
from service.api.schemas import RenderParams
from service.mesh_cache import MeshCache
from service.planning import Resolved, view_meta
from service.render.job import MeshData, RenderJob
from service.render.methods import METHODS
from service.render.pool import RenderPool
from service.scene import views
from service.scene.mesh import Geometry, MeshError, content_id, load_mesh
from service.scene.samples import DEFAULT_SAMPLE, get_sample
from service.settings import Settings


def check_limits(p: RenderParams, s: Settings) -> None:
    if p.width > s.max_side or p.height > s.max_side:
        side = "width" if p.width > s.max_side else "height"
        raise ApiError(422, ["params", side], f"{side} {getattr(p, side)} exceeds SSAO_MAX_SIDE={s.max_side}")
    gy, gx = views.guard_pixels(p.width, p.height, p.guard_band)
    if (p.width + 2 * gx) * (p.height + 2 * gy) > s.max_pixels and p.width * p.height <= s.max_pixels:
        raise ApiError(
            422,
            ["params", "guard_band"],
            f"{p.width}x{p.height} pixels with a guard band of {gx}x{gy} exceeds SSAO_MAX_PIXELS={s.max_pixels}",
        )
    if p.width * p.height > s.max_pixels:
        raise ApiError(422, ["params", "width"], f"{p.width}x{p.height} pixels exceeds SSAO_MAX_PIXELS={s.max_pixels}")
    if p.samples is not None and p.method in METHODS:
        setting = (
            ("SSAO_MAX_REFERENCE_RAYS", s.max_reference_rays)
            if p.method == "reference"
            else ("SSAO_MAX_SAMPLES", s.max_samples)
        )
        limit = min(setting[1], METHODS[p.method].max_samples)
        if p.samples > limit:
            raise ApiError(
                422,
                ["params", "samples"],
                f"samples {p.samples} exceeds the limit {limit} for {p.method} ({setting[0]}={setting[1]})",
            )
    n = len(p.cameras) if p.cameras else (len(p.orbit.views) if p.orbit else 1)
    if n > s.max_cameras:
        raise ApiError(
            422,
            ["params", "cameras" if p.cameras else "orbit"],
            f"{n} views exceeds SSAO_MAX_CAMERAS={s.max_cameras}",
        )


async def resolve_geometry(p: RenderParams, mesh: UploadFile | None, cache: MeshCache, s: Settings) -> Resolved:
    if mesh is not None and (p.sample is not None or p.mesh_id is not None):
        raise ApiError(
            422,
            ["params", "sample" if p.sample else "mesh_id"],
            "give a mesh file or a sample/mesh_id, not both",
        )
    if p.mesh_id is not None:
        g = cache.get(p.mesh_id)
        if g is None:
            raise ApiError(
                404,
                ["params", "mesh_id"],
                f"mesh {p.mesh_id} is not cached here (never uploaded, evicted or deleted): upload it again",
                "unknown_mesh",
            )
        return Resolved(g, None, 0.0)
    if mesh is None:
        sample = get_sample(p.sample or DEFAULT_SAMPLE)
        return Resolved(sample.geometry, sample, 0.0)
    data = await mesh.read()
    t0 = time.perf_counter()
    g = await parse_mesh(data, mesh.filename, p.normals, p.crease_angle_deg, cache, s)
    return Resolved(g, None, round((time.perf_counter() - t0) * 1000, 3))


async def parse_mesh(
    data: bytes, filename: str | None, normals: str, crease: float, cache: MeshCache, s: Settings
) -> Geometry:
    try:
        cached = cache.get(content_id(data, filename, normals, crease))
        if cached is not None:
            return cached  # the same bytes were parsed before: skip the parse
        # Parsing is CPU work in Python: a thread keeps the event loop answering meanwhile.
        g = await run_in_threadpool(load_mesh, data, filename, None, normals, crease, s.max_triangles)
    except MeshError as exc:
        msg = str(exc).replace(
            f"limit of {s.max_triangles} triangles", f"limit of {s.max_triangles} triangles (SSAO_MAX_TRIANGLES)"
        )
        raise ApiError(422, ["body", "mesh"], msg, "invalid_mesh") from None
    cached = cache.get(g.mesh_id)
    if cached is not None:
        return cached
    cache.put(g)
    return g


def mesh_data(g: Geometry) -> MeshData:
    return MeshData(g.mesh_id, g.vertices, g.normals, g.faces)


async def run_jobs(request: Request, pool: RenderPool, jobs: list[RenderJob], r: Resolved) -> list[dict[str, Any]]:
    """Run the views of one request; stop early if the client goes.

    The first view is admitted like any request (or refused with 503); the rest of a batch follow it, at
    most one per worker in flight, so a long batch neither bypasses the queue bound nor crowds out others."""
    data = mesh_data(r.geometry)
    window = asyncio.Semaphore(max(pool.size, 1))
    first = pool.submit(jobs[0], data)
    futures: list[asyncio.Future[dict[str, Any]]] = [first]

    async def view(i: int, job: RenderJob) -> dict[str, Any]:
        async with window:
            fut = first if i == 0 else pool.submit(job, data, admitted=True)
            if i:
                futures.append(fut)
            return await fut

    tasks = [asyncio.ensure_future(view(i, job)) for i, job in enumerate(jobs)]
    gathered = asyncio.gather(*tasks)
    watcher = asyncio.ensure_future(_watch_disconnect(request))
    try:
        done, _ = await asyncio.wait({gathered, watcher}, return_when=asyncio.FIRST_COMPLETED)
        if gathered not in done:
            raise ApiError(499, ["client"], "client disconnected")
        payloads = gathered.result()
    finally:
        watcher.cancel()
        for t in tasks:  # one view failed or the client left: the others are not wanted any more
            t.cancel()
        for f in futures:
            f.cancel()  # a job not yet taken by a worker frees its place in the queue
    metrics = request.app.state.metrics
    results = [meta_and_images(job, pl, r, pool) for job, pl in zip(jobs, payloads, strict=True)]
    for res in results:
        metrics.observe_render(res["meta"]["method"], res["meta"]["timings_ms"])
    return results


async def _watch_disconnect(request: Request) -> None:
    while not await request.is_disconnected():
        await asyncio.sleep(0.1)


def meta_and_images(job: RenderJob, payload: dict[str, Any], r: Resolved, pool: RenderPool) -> dict[str, Any]:
    return {"images": payload["images"], "meta": view_meta(job, payload, r, pool.renderer)}


def to_json(result: dict[str, Any]) -> dict[str, Any]:
    return {
        "images": {k: base64.b64encode(v).decode("ascii") for k, v in result["images"].items()},
        "meta": result["meta"],
    }
