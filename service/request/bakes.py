"""Bake jobs: parameters, limits and the job store (no FastAPI here).

A bake is long work (seconds to minutes), so it is a job: ``POST /v1/bakes`` checks it and queues it, the
client polls its status and downloads the files. The store is bounded (jobs, queued jobs, bytes of results),
forgets finished jobs after ``SSAO_BAKE_TTL_S``, runs at most ``SSAO_BAKE_WORKERS`` bakes at once, each on a
worker process of its own (service.render.bake_worker), cancels by message (or by killing a worker that does
not answer), and runs a job again, once, on a fresh process when its worker dies.

Bake ids carry the load balancer's routing key: ``<16 hex>-<key>``, where the key is the one nginx hashed
the POST on (``X-SSAO-Route-Key``, set by deploy/nginx) or the client's ``X-SSAO-Mesh-Id``. nginx hashes a
``/v1/bakes/{id}`` request on the key inside the id, so status and files come from the replica that holds the
job whichever replica the client's connection would otherwise reach.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import re
import secrets
import threading
import time
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from service.render.bake import BakeCancelled
from service.render.bake_worker import BakeFailed, BakeJob, BakeTimedOut, BakeWorker, BakeWorkerDied
from service.request.errors import RequestError
from service.request.fields import Direction
from service.scene.bake_source import BakeSource

log = logging.getLogger("service.bakes")

OUTPUT_FILES = {"vertex": ("vertex_ao.npy", "mesh.ply"), "texture": ("texture.png", "mesh.glb")}
FILE_NAMES = tuple(name for names in OUTPUT_FILES.values() for name in names)
STATUSES = ("queued", "running", "done", "failed", "cancelled")
FINISHED = ("done", "failed", "cancelled")
ROUTE_KEY = re.compile(r"^[A-Za-z0-9_.-]{1,128}$")
BAKE_ID = re.compile(r"^[0-9a-f]{16}-[A-Za-z0-9_.-]{1,128}$")


def _finite(v: float) -> float:
    if not math.isfinite(v):
        raise ValueError("must be a finite number")
    return v


Finite = Annotated[float, AfterValidator(_finite)]


class BakeParams(BaseModel):
    """The ``params`` JSON of ``POST /v1/bakes``."""

    model_config = ConfigDict(extra="forbid")

    outputs: list[Literal["vertex", "texture"]] = Field(
        default_factory=lambda: ["vertex", "texture"],
        min_length=1,
        description="vertex: vertex_ao.npy and mesh.ply; texture: texture.png and mesh.glb",
    )
    texture_size: int = Field(1024, ge=16, description="texture side in texels (at most SSAO_BAKE_MAX_TEXTURE_SIZE)")
    samples: int = Field(64, ge=1, description="AO rays a texel or vertex (at most SSAO_BAKE_MAX_SAMPLES)")
    radius: Finite | None = Field(
        None, gt=0, description="AO radius in world units; default 0.1 x bbox diagonal, as for renders"
    )
    uv: Literal["file", "generate", "auto"] = Field(
        "auto", description="file: the mesh's own UVs (422 without); generate: a new atlas; auto: file, else generate"
    )
    margin_px: int = Field(16, ge=0, le=1024, description="texels each chart is dilated by")
    ground: bool = Field(False, description="an infinite floor facing up under the lowest point occludes too")
    up: Direction = Field(
        (0.0, 1.0, 0.0), description="the world's up, the floor's normal: [0, 0, 1] for a Z-up file (many STL files)"
    )
    bits: Literal[8, 16] = Field(8, description="bits per texel of texture.png")
    mesh_id: str | None = Field(None, max_length=128, description="a mesh uploaded before to /v1/meshes")
    normals: Literal["auto", "smooth", "flat"] = Field("auto", description="as for renders")
    crease_angle_deg: Finite = Field(30.0, ge=0, le=180)
    denoise: bool = Field(
        False, description="cross-bilateral filter over surface neighbours after tracing (less noise, a little bias)"
    )
    seed: int = Field(0, ge=0, le=2**62, description="ray pattern seed; the same inputs give the same result")


def check_params(p: BakeParams, s: Any) -> None:
    """Limits that need no mesh (settings: service.settings.Settings)."""
    if "texture" in p.outputs and p.texture_size > s.bake_max_texture_size:
        raise RequestError(
            422,
            ["params", "texture_size"],
            f"texture_size {p.texture_size} exceeds SSAO_BAKE_MAX_TEXTURE_SIZE={s.bake_max_texture_size}",
        )
    if p.samples > s.bake_max_samples:
        raise RequestError(
            422, ["params", "samples"], f"samples {p.samples} exceeds SSAO_BAKE_MAX_SAMPLES={s.bake_max_samples}"
        )


def rays_upper_bound(p: BakeParams, vertices: int) -> int:
    texels = p.texture_size**2 if "texture" in p.outputs else 0
    points = vertices if "vertex" in p.outputs else 0
    return (texels + points) * p.samples


def check_source(p: BakeParams, source: BakeSource, s: Any) -> None:
    """Limits and requirements that need the parsed mesh."""
    if "texture" in p.outputs and p.uv == "file" and source.corner_uv is None:
        raise RequestError(
            422,
            ["params", "uv"],
            f"uv 'file' needs the mesh's own texture coordinates, but {source.uv_missing}; "
            "use uv 'generate' (a new atlas) or 'auto'",
            "no_uv",
        )
    rays = rays_upper_bound(p, len(source.vertices))
    if rays > s.bake_max_rays:
        loc = "texture_size" if "texture" in p.outputs else "samples"
        raise RequestError(
            422,
            ["params", loc],
            f"this bake traces up to {rays} rays ((texture_size² + vertices) x samples), more than "
            f"SSAO_BAKE_MAX_RAYS={s.bake_max_rays}: lower texture_size or samples",
        )


def new_bake_id(route_key: str | None) -> str:
    key = route_key if route_key and ROUTE_KEY.match(route_key) else secrets.token_hex(16)
    return f"{secrets.token_hex(8)}-{key}"


# --------------------------------------------------------------------------------------------------
# uploaded files kept for bakes by mesh id
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SourceFile:
    data: bytes
    filename: str | None
    normals: str
    crease_angle_deg: float


class SourceCache:
    """Mesh files by mesh id, least recently used dropped first past ``max_bytes``: a bake by ``mesh_id``
    needs the file itself (its vertex order and UVs), which the render cache's Geometry does not keep."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._items: OrderedDict[str, SourceFile] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def remember(self, mesh_id: str, data: bytes, filename: str | None, normals: str, crease: float) -> None:
        with self._lock:
            old = self._items.pop(mesh_id, None)
            if old is not None:
                self._bytes -= len(old.data)
            if len(data) > self.max_bytes:
                return
            self._items[mesh_id] = SourceFile(data, filename, normals, crease)
            self._bytes += len(data)
            while self._bytes > self.max_bytes:
                _, gone = self._items.popitem(last=False)
                self._bytes -= len(gone.data)

    def get(self, mesh_id: str) -> SourceFile | None:
        with self._lock:
            item = self._items.get(mesh_id)
            if item is not None:
                self._items.move_to_end(mesh_id)
            return item

    def forget(self, mesh_id: str) -> None:
        with self._lock:
            old = self._items.pop(mesh_id, None)
            if old is not None:
                self._bytes -= len(old.data)

    @property
    def nbytes(self) -> int:
        return self._bytes


# --------------------------------------------------------------------------------------------------
# the job store
# --------------------------------------------------------------------------------------------------


@dataclass
class BakeRecord:
    bake_id: str
    params: dict[str, Any]
    job: BakeJob | None
    status: str = "queued"
    stage: str = "queued"
    progress: float = 0.0
    error: str | None = None
    files: dict[str, bytes] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)
    timings_ms: dict[str, float] = field(default_factory=dict)
    attempts: int = 0
    created_at: float = field(default_factory=time.time)
    started: float | None = None  # monotonic
    finished: float | None = None  # monotonic
    cancel: threading.Event = field(default_factory=threading.Event)

    @property
    def nbytes(self) -> int:
        return sum(len(b) for b in self.files.values())

    def eta_s(self) -> float | None:
        if self.status != "running" or self.started is None or self.progress < 0.02:
            return None
        elapsed = time.monotonic() - self.started
        return round(elapsed * (1.0 - self.progress) / self.progress, 2)

    def on_progress(self, stage: str, fraction: float) -> None:
        # Called from the runner's helper thread: plain attribute writes, read by the event loop.
        # Never backwards within an attempt (a retry resets it to 0 itself).
        self.stage = stage
        self.progress = max(self.progress, min(1.0, float(fraction)))


class BakeStore:
    def __init__(
        self,
        workers: int = 1,
        queue_size: int = 8,
        max_jobs: int = 64,
        ttl_s: float = 3600.0,
        timeout_s: float = 900.0,
        result_bytes: int = 1 << 30,
        source_bytes: int = 256 << 20,
        worker_config: dict[str, Any] | None = None,
        start_timeout_s: float = 60.0,
    ) -> None:
        self.queue_size = queue_size
        self.max_jobs = max_jobs
        self.ttl_s = ttl_s
        self.timeout_s = timeout_s
        self.result_bytes = result_bytes
        self.sources = SourceCache(source_bytes)
        config = worker_config or {}
        self.workers = [BakeWorker(i, config, start_timeout_s) for i in range(workers)]
        self._jobs: OrderedDict[str, BakeRecord] = OrderedDict()
        self._queue: asyncio.Queue[str] | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._executor: ThreadPoolExecutor | None = None
        self.restarts = 0
        self._closed = False

    @classmethod
    def from_settings(cls, s: Any) -> BakeStore:
        return cls(
            workers=s.bake_workers,
            queue_size=s.bake_queue_size,
            max_jobs=s.bake_max_jobs,
            ttl_s=s.bake_ttl_s,
            timeout_s=s.bake_timeout_s,
            result_bytes=s.bake_result_bytes,
            source_bytes=s.bake_source_bytes,
            worker_config={"nice": s.bake_nice, "lp_num_threads": s.lp_num_threads},
            start_timeout_s=s.worker_start_timeout_s,
        )

    # -- life -----------------------------------------------------------------------------------------
    async def start(self) -> None:
        """Runner tasks; the worker processes start with their first bake (a service that never bakes
        never starts one)."""
        self._queue = asyncio.Queue()
        self._closed = False
        self._executor = ThreadPoolExecutor(max_workers=len(self.workers) + 1, thread_name_prefix="ssao-bake")
        self._tasks = [asyncio.create_task(self._runner(w), name=f"bake-{w.index}") for w in self.workers]

    async def close(self) -> None:
        self._closed = True
        executor, self._executor = self._executor, None
        if executor is None:
            return  # never started, or closed already
        for rec in self._jobs.values():
            if rec.status in ("queued", "running"):
                rec.cancel.set()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks = []
        loop = asyncio.get_running_loop()
        await asyncio.gather(*(loop.run_in_executor(executor, w.stop) for w in self.workers))
        executor.shutdown(wait=False)

    # -- state ----------------------------------------------------------------------------------------
    @property
    def queued(self) -> int:
        return sum(r.status == "queued" for r in self._jobs.values())

    @property
    def running(self) -> int:
        return sum(r.status == "running" for r in self._jobs.values())

    def __len__(self) -> int:
        return len(self._jobs)

    def _sweep(self) -> None:
        """Forget expired finished jobs, then the oldest finished ones past the byte budget."""
        now = time.monotonic()
        for bid, rec in list(self._jobs.items()):
            if rec.finished is not None and now - rec.finished > self.ttl_s:
                del self._jobs[bid]
        total = sum(r.nbytes for r in self._jobs.values())
        for bid, rec in list(self._jobs.items()):
            if total <= self.result_bytes:
                break
            if rec.status in FINISHED:
                total -= rec.nbytes
                del self._jobs[bid]

    def get(self, bake_id: str) -> BakeRecord | None:
        self._sweep()
        return self._jobs.get(bake_id)

    def expires_in_s(self, rec: BakeRecord) -> float | None:
        if rec.finished is None:
            return None
        return round(max(0.0, self.ttl_s - (time.monotonic() - rec.finished)), 1)

    # -- requests -------------------------------------------------------------------------------------
    def submit(self, bake_id: str, params: dict[str, Any], job: BakeJob) -> BakeRecord:
        if self._closed or self._queue is None:
            raise RequestError(503, ["bakes"], "the bake service is not running", "unavailable", {"Retry-After": "1"})
        self._sweep()
        if self.queued >= self.queue_size + max(0, len(self.workers) - self.running):
            raise RequestError(
                429,
                ["bakes"],
                f"{self.running} bakes are running and {self.queued} are queued (SSAO_BAKE_QUEUE_SIZE="
                f"{self.queue_size}): try again later",
                "too_many_bakes",
                {"Retry-After": "5"},
            )
        while len(self._jobs) >= self.max_jobs:
            old = next((bid for bid, r in self._jobs.items() if r.status in FINISHED), None)
            if old is None:
                raise RequestError(
                    429,
                    ["bakes"],
                    f"{len(self._jobs)} bakes are in progress (SSAO_BAKE_MAX_JOBS={self.max_jobs}): try again later",
                    "too_many_bakes",
                    {"Retry-After": "5"},
                )
            del self._jobs[old]
        rec = BakeRecord(bake_id, params, job)
        self._jobs[bake_id] = rec
        self._queue.put_nowait(bake_id)
        return rec

    def cancel(self, bake_id: str) -> BakeRecord | None:
        """Cancel a queued or running bake (it stays, as ``cancelled``, until it expires)."""
        rec = self._jobs.get(bake_id)
        if rec is None:
            return None
        if rec.status == "queued":
            self._finish(rec, "cancelled", "cancelled before it started")
        elif rec.status == "running":
            rec.cancel.set()
            rec.stage = "cancelling"
        return rec

    def forget(self, bake_id: str) -> bool:
        return self._jobs.pop(bake_id, None) is not None

    # -- running ----------------------------------------------------------------------------------------
    def _finish(self, rec: BakeRecord, status: str, error: str | None = None) -> None:
        rec.status = status
        rec.error = error
        rec.stage = status
        rec.finished = time.monotonic()
        if status == "done":
            rec.progress = 1.0
        rec.job = None  # the mesh arrays are not needed any more

    async def _runner(self, worker: BakeWorker) -> None:
        assert self._queue is not None and self._executor is not None
        loop = asyncio.get_running_loop()
        executor = self._executor
        while True:
            bake_id = await self._queue.get()
            rec = self._jobs.get(bake_id)
            if rec is None or rec.status != "queued" or rec.job is None:
                continue
            rec.status, rec.stage, rec.started = "running", "starting", time.monotonic()
            deadline = rec.started + self.timeout_s
            for attempt in (1, 2):
                rec.attempts = attempt
                try:
                    payload = await loop.run_in_executor(
                        executor, worker.run, rec.job, rec.on_progress, rec.cancel, deadline
                    )
                except BakeCancelled:
                    self._finish(rec, "cancelled", "cancelled while running")
                except BakeWorkerDied as exc:
                    self.restarts += 1
                    log.warning("bake worker died", extra={"bake_id": bake_id, "attempt": attempt})
                    if rec.cancel.is_set():
                        self._finish(rec, "cancelled", "cancelled while running")
                        break
                    if attempt == 1 and time.monotonic() < deadline:
                        rec.progress, rec.stage = 0.0, "retrying"
                        continue  # once more, on a fresh process
                    self._finish(rec, "failed", f"the bake worker died during this bake (retried once): {exc}")
                except BakeTimedOut as exc:
                    self._finish(rec, "failed", str(exc))
                except BakeFailed as exc:
                    self._finish(rec, "failed", str(exc).splitlines()[0])
                except Exception as exc:  # a bug in the store: the job fails, the service goes on
                    log.exception("bake runner error")
                    self._finish(rec, "failed", f"{type(exc).__name__}: {exc}")
                else:
                    rec.files = payload["files"]
                    rec.info = payload.get("info", {})
                    rec.timings_ms = payload.get("timings_ms", {})
                    self._finish(rec, "done")
                break
            self._sweep()
