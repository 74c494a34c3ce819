"""A pool of render worker processes, each owning one EGL context, fed from a bounded queue.

Why processes: moderngl holds the GIL inside GL calls, so a render in a thread of the server would
freeze its event loop for the whole frame. Workers are started with ``spawn`` (EGL and fork do not mix).

The pool lives in the server's event loop. Each worker has a slot task that is handed jobs from the shared
queue and talks to its process through a blocking Connection in a helper thread (the thread waits in
``poll``, which releases the GIL). A job goes to an idle worker that already holds its mesh where one does
(`_dispatch`): handed to whichever slot had waited longest, one client's views of a mesh went to the
workers in turn, and each built the mesh's GPU copy, level of detail and BVH again. Deadlines count from
submission: a job still queued at its deadline is dropped, a job still rendering is abandoned and its
worker replaced, since GL work cannot be interrupted.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import multiprocessing as mp
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from service.render import worker as worker_module
from service.render.job import MeshData, RenderJob

log = logging.getLogger("service.pool")


class PoolError(RuntimeError):
    status = 503


class PoolFull(PoolError):
    """Every worker is busy and the queue is full: come back later (503 + Retry-After)."""


class PoolClosed(PoolError):
    """The pool is shutting down or has not started."""


class JobTimeout(PoolError):
    status = 504


class WorkerLost(PoolError):
    """The worker died during the job, twice (the pool retries once on a fresh worker)."""


class RenderFailed(RuntimeError):
    """The worker answered with an error: a bug, or a resource the driver refused."""


class _WorkerDied(Exception):
    pass


class _Deadline(Exception):
    pass


class Worker:
    """One worker process and its connection. Blocking methods; called from helper threads."""

    def __init__(self, index: int, config: dict[str, Any], mesh_cache: int) -> None:
        self.index = index
        self.config = config
        self.mesh_cache = mesh_cache
        self.process: mp.process.BaseProcess | None = None
        self.conn: Any = None
        self.info: dict[str, Any] = {}
        # Mirror of the worker's GPU mesh cache: the same LRU rule on the same sequence of jobs.
        self.meshes: OrderedDict[str, None] = OrderedDict()
        self.jobs_done = 0
        self.lock: asyncio.Lock | None = None  # one conversation on the connection at a time

    def start(self, timeout: float) -> dict[str, Any]:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(
            target=worker_module.main,
            args=(child, self.config),
            name=f"ssao-render-{self.index}",
            daemon=True,
        )
        proc.start()
        child.close()
        self.process, self.conn = proc, parent
        self.meshes.clear()
        if not parent.poll(timeout):
            self.kill()
            raise RuntimeError(f"render worker {self.index} did not start within {timeout:g} s")
        try:
            kind, payload = parent.recv()
        except (EOFError, OSError) as exc:
            self.kill()
            raise RuntimeError(f"render worker {self.index} died while starting") from exc
        if kind != "ready":
            self.kill()
            raise RuntimeError(f"render worker {self.index} could not create a GL context: {payload}")
        self.info = payload
        return payload

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.is_alive()

    def call(self, msg: tuple[Any, ...], deadline: float) -> tuple[Any, ...]:
        assert self.conn is not None
        try:
            self.conn.send(msg)
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise _Deadline()
                if self.conn.poll(min(remaining, 0.25)):
                    return self.conn.recv()
                if not self.alive:
                    raise _WorkerDied()
        except (EOFError, OSError, BrokenPipeError) as exc:
            raise _WorkerDied() from exc

    def note_mesh(self, mesh_id: str) -> None:
        self.meshes[mesh_id] = None
        self.meshes.move_to_end(mesh_id)
        while len(self.meshes) > max(self.mesh_cache, 1):
            self.meshes.popitem(last=False)

    def stop(self, timeout: float = 5.0) -> None:
        if self.conn is not None:
            with contextlib.suppress(Exception):
                self.conn.send(("stop",))
        if self.process is not None:
            self.process.join(timeout)
        self.kill()

    def kill(self) -> None:
        if self.process is not None and self.process.is_alive():
            self.process.kill()
            self.process.join(5)
        if self.conn is not None:
            with contextlib.suppress(Exception):
                self.conn.close()
        self.process, self.conn = None, None


@dataclass
class _Item:
    job: RenderJob
    mesh: MeshData | None
    future: asyncio.Future[dict[str, Any]]
    deadline: float
    submitted: float = field(default_factory=time.monotonic)
    started: bool = False  # a worker has taken it


class RenderPool:
    def __init__(
        self,
        size: int,
        queue_size: int,
        job_timeout_s: float,
        start_timeout_s: float = 60.0,
        mesh_cache: int = 8,
        lp_num_threads: int | None = None,
        on_event: Callable[[str, dict[str, Any]], None] | None = None,
        nice: int = 0,
    ) -> None:
        self.size = size
        self.queue_size = queue_size
        self.job_timeout_s = job_timeout_s
        self.start_timeout_s = start_timeout_s
        config = {"mesh_cache": mesh_cache, "lp_num_threads": lp_num_threads, "nice": nice}
        self.workers = [Worker(i, config, mesh_cache) for i in range(size)]
        self._queue: deque[_Item] | None = None  # jobs no worker has taken yet, in order
        self._idle: dict[int, asyncio.Future[_Item]] = {}  # idle slots by worker, longest idle first
        self._slots: list[asyncio.Task[None]] = []
        self._executor = ThreadPoolExecutor(max_workers=size + 1, thread_name_prefix="ssao-pool")
        self._busy = 0
        self._closing = True
        self.restarts = 0
        self.on_event = on_event or (lambda name, data: None)

    # -- life -----------------------------------------------------------------------------------------
    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._queue = deque()
        await asyncio.gather(
            *(loop.run_in_executor(self._executor, w.start, self.start_timeout_s) for w in self.workers)
        )
        self._closing = False
        for w in self.workers:
            w.lock = asyncio.Lock()
        self._slots = [asyncio.create_task(self._slot(w), name=f"slot-{w.index}") for w in self.workers]
        log.info("render pool started", extra={"workers": self.size, "renderer": self.renderer})

    async def close(self, drain_timeout_s: float = 30.0) -> None:
        """Stop taking jobs, let queued and running ones finish (up to a limit), stop the workers."""
        self._closing = True
        end = time.monotonic() + drain_timeout_s
        while (self._busy or self.queued) and time.monotonic() < end:
            await asyncio.sleep(0.05)
        for t in self._slots:
            t.cancel()
        for t in self._slots:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        loop = asyncio.get_running_loop()
        await asyncio.gather(*(loop.run_in_executor(self._executor, w.stop) for w in self.workers))
        if self._queue is not None:
            while self._queue:
                item = self._queue.popleft()
                if not item.future.done():
                    item.future.set_exception(PoolClosed("the service is shutting down"))
        self._executor.shutdown(wait=False)

    # -- state ----------------------------------------------------------------------------------------
    @property
    def renderer(self) -> str:
        names = {w.info.get("renderer", "") for w in self.workers if w.info}
        return ", ".join(sorted(n for n in names if n)) or "unknown"

    @property
    def queued(self) -> int:
        # Items whose future is done (client gone, deadline passed) wait to be skipped: they hold no place.
        if self._queue is None:
            return 0
        return sum(not item.future.done() for item in self._queue)

    @property
    def busy(self) -> int:
        return self._busy

    @property
    def alive(self) -> int:
        return sum(w.alive for w in self.workers)

    @property
    def ready(self) -> bool:
        return not self._closing and self.alive == self.size

    # -- jobs -----------------------------------------------------------------------------------------
    def _enqueue(self, item: _Item, admitted: bool = False) -> asyncio.Future[dict[str, Any]]:
        if self._closing or self._queue is None:
            raise PoolClosed("the render pool is not running")
        # Jobs beyond one per idle worker wait in the queue; past its bound, refuse at once. A later view
        # of a batch whose first view was admitted is `admitted`: the batch is refused whole or not at all.
        waiting = self.queued + self._busy - self.size
        if not admitted and waiting >= self.queue_size:
            raise PoolFull(f"all {self.size} render workers are busy and {self.queue_size} jobs are queued")
        self._queue.append(item)
        self._dispatch()
        return item.future

    def _dispatch(self) -> None:
        """Hand queued jobs to idle slots, in order: each to an idle worker that holds its mesh if one does
        (its GPU copy, level of detail and BVH are built; a dense scan's second view on the other worker
        cost 2.05 s against 0.11-0.17 s cached), else to the worker idle longest. A busy worker that holds
        the mesh is not waited for: a free worker now beats a warm one later."""
        assert self._queue is not None
        while self._queue and self._idle:
            item = self._queue.popleft()
            if item.future.done():  # cancelled while queued: the client is gone or its deadline passed
                continue
            for i in [i for i, slot in self._idle.items() if slot.done()]:  # a slot being cancelled
                del self._idle[i]
            if not self._idle:
                self._queue.appendleft(item)
                return
            index = next((i for i in self._idle if item.job.mesh_id in self.workers[i].meshes), None)
            self._busy += 1  # from the hand-over: admission counts it with the queue's items at once
            self._idle.pop(next(iter(self._idle)) if index is None else index).set_result(item)

    def submit(
        self,
        job: RenderJob,
        mesh: MeshData | None,
        *,
        timeout_s: float | None = None,
        admitted: bool = False,
    ) -> asyncio.Future[dict[str, Any]]:
        """Queue a job; the future resolves to the worker's payload or raises a PoolError/RenderFailed.

        Cancelling the future before a worker takes the job removes it (a client that went away)."""
        loop = asyncio.get_running_loop()
        timeout = timeout_s or self.job_timeout_s
        item = _Item(job, mesh, loop.create_future(), time.monotonic() + timeout)
        fut = self._enqueue(item, admitted)
        # The request's answer is due at its deadline whatever the workers are doing: a queued job does not
        # wait for a busy worker's own deadline first. (A running one is also abandoned by its slot.)
        timer = loop.call_later(timeout, self._expire, item, timeout)
        fut.add_done_callback(lambda _: timer.cancel())
        return fut

    @staticmethod
    def _expire(item: _Item, timeout: float) -> None:
        if item.future.done():
            return
        if item.started:
            item.future.set_exception(JobTimeout(f"render did not finish within {timeout:g} s"))
        else:
            item.future.set_exception(JobTimeout("the request's deadline passed while it was queued"))

    async def control(self, msg: tuple[Any, ...], worker_index: int | None = None) -> list[dict[str, Any]]:
        """Send a control message to every worker (or one), directly; used for stats and fault tests."""
        loop = asyncio.get_running_loop()
        targets = self.workers if worker_index is None else [self.workers[worker_index]]
        out = []
        for w in targets:
            assert w.lock is not None
            async with w.lock:
                try:
                    reply = await loop.run_in_executor(self._executor, w.call, msg, time.monotonic() + 10)
                    out.append(reply[1] if reply[0] == "ok" else {"error": reply[-1]})
                except (_WorkerDied, _Deadline):
                    await self._restart(w, loop, "lost during a control message")
                    out.append({"error": "worker unavailable"})
        return out

    async def _slot(self, worker: Worker) -> None:
        loop = asyncio.get_running_loop()
        while True:
            handed: asyncio.Future[_Item] = loop.create_future()
            self._idle[worker.index] = handed
            self._dispatch()
            try:
                item = await handed
            except asyncio.CancelledError:  # closing; a job handed over in the meantime goes back, not lost
                if self._queue is not None and handed.done() and not handed.cancelled():
                    self._busy -= 1
                    self._queue.appendleft(handed.result())
                raise
            finally:
                if self._idle.get(worker.index) is handed:
                    del self._idle[worker.index]
            if item.future.done() or time.monotonic() >= item.deadline:
                self._busy -= 1
                if not item.future.done():
                    item.future.set_exception(JobTimeout("the request's deadline passed while it was queued"))
                continue
            item.started = True
            assert worker.lock is not None
            try:
                async with worker.lock:
                    result = await self._run(worker, item, loop)
                if not item.future.done():
                    item.future.set_result(result)
            except Exception as exc:
                if not item.future.done():
                    item.future.set_exception(exc)
            finally:
                self._busy -= 1

    async def _run(self, worker: Worker, item: _Item, loop: asyncio.AbstractEventLoop) -> dict[str, Any]:
        for attempt in (0, 1):
            if not worker.alive:
                await self._restart(worker, loop, "found dead")
            job = item.job
            if item.mesh is not None and job.mesh_id not in worker.meshes:
                job = dataclasses.replace(job, mesh=item.mesh)
            t0 = time.monotonic()
            try:
                reply = await loop.run_in_executor(self._executor, worker.call, ("render", job), item.deadline)
            except _Deadline:
                await self._restart(worker, loop, "deadline passed mid-render")
                raise JobTimeout(f"render did not finish within {self.job_timeout_s:g} s") from None
            except _WorkerDied:
                await self._restart(worker, loop, "died mid-job")
                if attempt == 0 and time.monotonic() < item.deadline:
                    continue  # retry once on the fresh worker
                raise WorkerLost("the render worker died during this job (retried once)") from None
            if reply[0] == "ok":
                worker.note_mesh(job.mesh_id)
                worker.jobs_done += 1
                payload = reply[1]
                payload["worker"] = worker.index
                payload["queue_ms"] = round((t0 - item.submitted) * 1000, 3)
                return payload
            _, kind, message = reply
            if kind == "mesh_not_cached" and item.mesh is not None and attempt == 0:
                worker.meshes.pop(job.mesh_id, None)
                continue
            raise RenderFailed(f"{kind}: {message}")
        raise WorkerLost("the render worker could not complete this job")

    async def _restart(self, worker: Worker, loop: asyncio.AbstractEventLoop, why: str) -> None:
        log.warning("restarting render worker", extra={"worker": worker.index, "reason": why})
        self.restarts += 1
        self.on_event("worker_restart", {"worker": worker.index, "reason": why})
        await loop.run_in_executor(self._executor, worker.kill)
        try:
            await loop.run_in_executor(self._executor, worker.start, self.start_timeout_s)
        except Exception as exc:  # the slot stays; the next job tries again
            log.error("render worker failed to restart", extra={"worker": worker.index, "error": str(exc)})
            raise WorkerLost(f"a render worker could not be restarted: {exc}") from None
