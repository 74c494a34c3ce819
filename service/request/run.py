"""One render request, from validated params to results: check limits, resolve the mesh, plan the views,
run them on the pool, attach metadata. Knows the pool, not HTTP: the API passes in how to tell that the
client has gone."""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from typing import Any

from service.render.job import MeshData, RenderJob
from service.render.pool import RenderPool
from service.request.errors import RequestError
from service.request.mesh_cache import MeshCache
from service.request.params import RenderParams, check_limits
from service.request.plan import add_ground, plan, view_meta
from service.request.resolve import Resolved, Upload, resolve_geometry
from service.settings import Settings

Disconnected = Callable[[], Awaitable[bool]]


async def render(
    p: RenderParams,
    upload: Upload | None,
    *,
    settings: Settings,
    pool: RenderPool,
    cache: MeshCache,
    disconnected: Disconnected,
) -> list[dict[str, Any]]:
    """Every view of a request as ``{"images": {name: bytes}, "meta": {...}}``, in order."""
    check_limits(p, settings)
    resolved = await resolve_geometry(p, upload, cache, settings)
    # Off the event loop: the ground and each view's fitted near/far are NumPy over the whole mesh (a few ms
    # a view for the 69k-triangle bunny, and a batch may hold hundreds of views).
    resolved, jobs = await asyncio.to_thread(_planned, p, resolved, settings, pool.renderer)
    return await run_jobs(pool, jobs, resolved, disconnected)


def _planned(
    p: RenderParams, r: Resolved, settings: Settings, renderer: str | None
) -> tuple[Resolved, list[RenderJob]]:
    resolved = add_ground(p, r)
    return resolved, plan(p, resolved, settings, renderer=renderer)


async def run_jobs(
    pool: RenderPool, jobs: list[RenderJob], r: Resolved, disconnected: Disconnected
) -> list[dict[str, Any]]:
    """Run the views of one request; stop early if the client goes.

    The first view is admitted like any request (or refused with 503); the rest of a batch follow it, at
    most one per worker in flight, so a long batch neither bypasses the queue bound nor crowds out others."""
    data = MeshData.of(r.geometry, r.hidden_faces)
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
    watcher = asyncio.ensure_future(_watch(disconnected))
    try:
        done, _ = await asyncio.wait({gathered, watcher}, return_when=asyncio.FIRST_COMPLETED)
        if gathered not in done:
            raise RequestError(499, ["client"], "client disconnected")
        payloads = gathered.result()
    finally:
        watcher.cancel()
        for t in tasks:  # one view failed or the client left: the others are not wanted any more
            t.cancel()
        for f in futures:
            f.cancel()  # a job not yet taken by a worker frees its place in the queue
    return [
        {"images": pl["images"], "meta": view_meta(job, pl, r, pool.renderer)}
        for job, pl in zip(jobs, payloads, strict=True)
    ]


async def _watch(disconnected: Disconnected) -> None:
    while not await disconnected():
        await asyncio.sleep(0.1)
