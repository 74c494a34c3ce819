"""The bake worker: a process of its own (spawned, lowered priority), so a bake that keeps every core busy
for seconds cannot starve the render workers or the server's event loop.

Protocol over a duplex multiprocessing Connection (pickled tuples):
  worker -> ("ready", info) once
  parent -> ("bake", BakeJob)
  worker -> ("progress", stage, fraction)*  then ("ok", payload) | ("cancelled",) | ("error", kind, message)
  parent -> ("cancel",)   at any time during a bake: seen between trace chunks (a few tenths of a second)
  parent -> ("stop",)     worker exits
The GL context (for the UV raster) is made on the first texture bake and kept, and so are the last meshes'
Embree scenes and per-vertex AO points (bake.PreparedScenes): a second bake of a mesh_id traces at once.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

from service.render import bake as bake_module
from service.render.bake_texture import UvRasterizer
from service.scene.bake_source import BakeSource

UV_MODES = ("file", "generate", "auto")
PROGRESS_INTERVAL_S = 0.1


@dataclass
class BakeJob:
    bake_id: str
    source: BakeSource
    options: bake_module.BakeOptions
    uv: str = "auto"  # file | generate | auto
    bits: int = 8
    png_compress_level: int = 6


class BakeFailed(RuntimeError):
    """The worker answered with an error (a bug, or a resource the driver refused)."""


class BakeWorkerDied(RuntimeError):
    pass


class BakeTimedOut(RuntimeError):
    pass


# --------------------------------------------------------------------------------------------------
# the work, in whichever process runs it
# --------------------------------------------------------------------------------------------------


class BakeContext:
    """What a bake process keeps between bakes: the GL context and rasteriser (lazily), the atlases, the
    Embree scenes and AO points."""

    def __init__(self) -> None:
        from service.scene.atlas import AtlasCache

        self.atlases = AtlasCache()
        self.scenes = bake_module.PreparedScenes()
        self._ctx: Any = None
        self._raster: UvRasterizer | None = None
        self.renderer = ""

    def rasterizer(self) -> UvRasterizer:
        if self._raster is None:
            from service.render.pipeline import create_context

            self._ctx = create_context()
            self._raster = UvRasterizer(self._ctx)
            with self._ctx:
                self.renderer = str(self._ctx.info.get("GL_RENDERER", ""))
        return self._raster

    def release(self) -> None:
        if self._raster is not None:
            self._raster.release()
            self._ctx.release()
        self._raster = self._ctx = None


def run_bake(
    job: BakeJob,
    state: BakeContext,
    report: bake_module.ProgressFn | None = None,
    cancelled: Callable[[], bool] | None = None,
) -> dict[str, Any]:
    """UVs (the file's or a new atlas), the arrays, the files. Returns {"files": {name: bytes}, "info", ...}."""
    from service.render import bake_outputs as enc

    report = report or (lambda stage, f: None)
    src, opts = job.source, job.options
    info: dict[str, Any] = {"vertices": len(src.vertices), "triangles": src.triangles, "radius": opts.radius}
    timings: dict[str, float] = {}
    corner_uv = None
    generated = False
    if "texture" in opts.outputs:
        if job.uv == "file" or (job.uv == "auto" and src.corner_uv is not None):
            if src.corner_uv is None:
                raise ValueError(f"uv 'file': {src.uv_missing}")
            corner_uv = src.corner_uv
            info["uv"] = "file"
        else:
            report("atlas", 0.01)
            t0 = time.perf_counter()
            atlas, hit = state.atlases.get(src.key, src.vertices, src.faces, opts.texture_size)
            timings["atlas"] = round((time.perf_counter() - t0) * 1000, 3)
            corner_uv, generated = atlas.corner_uv, True
            info.update(uv="generated", charts=atlas.charts, atlas_cached=hit)
    face_map_fn = state.rasterizer().face_map if corner_uv is not None else None
    arrays = bake_module.bake_arrays(src, opts, corner_uv, face_map_fn, report, cancelled, state.scenes)
    timings.update(arrays.timings_ms)
    info.update(arrays.info)
    t0 = time.perf_counter()
    files: dict[str, bytes] = {}
    if arrays.vertex_ao is not None:
        files["vertex_ao.npy"] = enc.npy(arrays.vertex_ao)
        files["mesh.ply"] = enc.ply_with_colours(src, arrays.vertex_ao)
        info["unreferenced_vertices"] = int((~src.referenced).sum())
    if arrays.texture is not None:
        assert corner_uv is not None
        png = enc.texture_png(arrays.texture, job.bits, job.png_compress_level)
        files["texture.png"] = png
        files["mesh.glb"] = enc.glb_with_occlusion(src, corner_uv, png)
        info["uv_generated"] = generated
    timings["encode"] = round((time.perf_counter() - t0) * 1000, 3)
    if state.renderer:
        info["renderer"] = state.renderer
    report("done", 1.0)
    return {"files": files, "info": info, "timings_ms": timings}


# --------------------------------------------------------------------------------------------------
# the child process
# --------------------------------------------------------------------------------------------------


class _Channel:
    """The child's side of one bake: throttled progress out, cancel messages in."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn
        self.cancel = False
        self.last = 0.0

    def cancelled(self) -> bool:
        while not self.cancel and self.conn.poll(0):
            if self.conn.recv()[0] == "cancel":
                self.cancel = True
        return self.cancel

    def report(self, stage: str, fraction: float) -> None:
        now = time.monotonic()
        if now - self.last >= PROGRESS_INTERVAL_S or fraction >= 1.0:
            self.last = now
            self.conn.send(("progress", stage, fraction))


def main(conn: Connection, config: dict[str, Any]) -> None:
    os.environ.setdefault("force_gl_names_reuse", "true")
    if config.get("lp_num_threads"):
        os.environ["LP_NUM_THREADS"] = str(config["lp_num_threads"])
    with contextlib.suppress(OSError):
        # Below the render workers and the server: the scheduler gives them the cores first, so a bake
        # soaks up idle time instead of queueing renders behind it.
        os.nice(int(config.get("nice", 10)))
    try:
        from service.render import bake_kernels, embree_native

        # Compile (or load from Numba's cache) the loops now, not in the first bake.
        bake_kernels.warm_up()
        embree_native.warm_up()
        state = BakeContext()
    except Exception as exc:
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", {"pid": os.getpid()}))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            break
        if msg[0] == "stop":
            break
        if msg[0] == "cancel":
            continue  # a cancel that arrived after its bake ended
        if msg[0] != "bake":
            conn.send(("error", "protocol", f"unknown message {msg[0]!r}"))
            continue
        job: BakeJob = msg[1]
        channel = _Channel(conn)
        try:
            payload = run_bake(job, state, channel.report, channel.cancelled)
            conn.send(("ok", payload))
        except bake_module.BakeCancelled:
            conn.send(("cancelled",))
        except ValueError as exc:
            conn.send(("error", "invalid", str(exc)))
        except Exception as exc:
            conn.send(("error", type(exc).__name__, f"{exc}\n{traceback.format_exc(limit=6)}"))
    state.release()


# --------------------------------------------------------------------------------------------------
# the parent's handle
# --------------------------------------------------------------------------------------------------


class BakeWorker:
    """One bake process. Blocking methods, called from a helper thread of the job store."""

    CANCEL_GRACE_S = 3.0  # a worker that does not stop this long after a cancel (in xatlas, say) is killed

    def __init__(self, index: int, config: dict[str, Any], start_timeout_s: float = 60.0) -> None:
        self.index = index
        self.config = config
        self.start_timeout_s = start_timeout_s
        self.process: mp.process.BaseProcess | None = None
        self.conn: Any = None
        self.lock = threading.Lock()

    @property
    def pid(self) -> int | None:
        return self.process.pid if self.process is not None else None

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.is_alive()

    def start(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=main, args=(child, self.config), name=f"ssao-bake-{self.index}", daemon=True)
        proc.start()
        child.close()
        self.process, self.conn = proc, parent
        if not parent.poll(self.start_timeout_s):
            self.kill()
            raise BakeWorkerDied(f"bake worker {self.index} did not start within {self.start_timeout_s:g} s")
        try:
            kind, payload = parent.recv()
        except (EOFError, OSError) as exc:
            self.kill()
            raise BakeWorkerDied(f"bake worker {self.index} died while starting") from exc
        if kind != "ready":
            self.kill()
            raise BakeWorkerDied(f"bake worker {self.index} could not start: {payload}")

    def ensure(self) -> None:
        if not self.alive:
            self.kill()
            self.start()

    def run(
        self,
        job: BakeJob,
        on_progress: Callable[[str, float], None],
        cancel: threading.Event,
        deadline: float,
    ) -> dict[str, Any]:
        """Run one bake to its end. Raises BakeCancelled, BakeWorkerDied, BakeTimedOut or BakeFailed; after
        any of the first three the process may be gone (``ensure`` starts a new one)."""
        self.ensure()
        assert self.conn is not None
        try:
            self.conn.send(("bake", job))
        except (OSError, BrokenPipeError) as exc:
            self.kill()
            raise BakeWorkerDied("the bake worker could not take the job") from exc
        cancel_sent: float | None = None
        while True:
            if cancel.is_set() and cancel_sent is None:
                with contextlib.suppress(OSError, BrokenPipeError):
                    self.conn.send(("cancel",))
                cancel_sent = time.monotonic()
            if cancel_sent is not None and time.monotonic() - cancel_sent > self.CANCEL_GRACE_S:
                self.kill()  # busy in something that cannot look at its messages: free the slot anyway
                raise bake_module.BakeCancelled()
            if time.monotonic() > deadline:
                self.kill()
                raise BakeTimedOut("the bake passed its deadline (SSAO_BAKE_TIMEOUT_S)")
            try:
                ready = self.conn.poll(0.1)
                msg = self.conn.recv() if ready else None
            except (EOFError, OSError) as exc:
                self.kill()
                raise BakeWorkerDied("the bake worker died during the job") from exc
            if msg is None:
                if not self.alive:
                    self.kill()
                    raise BakeWorkerDied("the bake worker died during the job")
                continue
            kind = msg[0]
            if kind == "progress":
                on_progress(msg[1], msg[2])
            elif kind == "ok":
                return msg[1]
            elif kind == "cancelled":
                raise bake_module.BakeCancelled()
            elif kind == "error":
                raise BakeFailed(f"{msg[1]}: {msg[2]}")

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
