"""Every limit and default of the service, read from ``SSAO_*`` environment variables."""

from __future__ import annotations

import os
from functools import lru_cache

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


def available_cpus() -> int:
    """CPUs this process may really use: its affinity mask, capped by a cgroup v2 CPU quota (containers)."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    try:
        quota, period = open("/sys/fs/cgroup/cpu.max").read().split()[:2]  # noqa: SIM115
        if quota != "max":
            n = min(n, max(1, int(int(quota) // int(period))))
    except (OSError, ValueError):
        pass
    return max(1, n)


# A frame has serial parts whatever llvmpipe's thread count: the worker's Python, llvmpipe's vertex and
# triangle setup on the calling thread, readback, PNG encoding. With a worker per core those of one frame
# overlap another's, and each worker still spreads a lone frame over the cores (llvmpipe_threads). Measured on
# 2 cores (512² bunny, default method, cached; three interleaved rounds, cells with < 3% CPU steal):
# 1 worker x 2 threads (the earlier default) 11-12 renders/s at 8 clients, 84-99 ms for one client; 2 x 1
# 14-17 renders/s, 118-122 ms; 2 x 2 14.6-14.8 renders/s, 86-92 ms. A worker holds ~390 MiB (bunny, three
# methods), hence the cap; a GPU host sets SSAO_WORKERS to the frames its GPU should take at once.
MAX_DEFAULT_WORKERS = 8
MAX_DEFAULT_LP_THREADS = 4  # beyond a few threads llvmpipe's one frame scales poorly, and busy workers share


def _default_workers() -> int:
    return max(1, min(available_cpus(), MAX_DEFAULT_WORKERS))


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="SSAO_", extra="ignore")

    host: str = "127.0.0.1"
    port: int = 8000

    workers: int = Field(default_factory=_default_workers, ge=1, le=64, description="render worker processes")
    queue_size: int = Field(8, ge=1, description="jobs waiting beyond those being rendered; more answer 503")
    request_timeout_s: float = Field(60.0, gt=0, description="deadline of one render job; past it 504")
    worker_start_timeout_s: float = Field(60.0, gt=0)
    lp_num_threads: int | None = Field(
        None, ge=1, description="LP_NUM_THREADS for llvmpipe in each worker; default: usable cores, at most 4"
    )

    # The render workers run below the server's CPU priority, so that its event loop (health checks, queueing,
    # 503s, writing responses) gets a core at once while every worker is busy. Measured with
    # tests/system/test_server.py's load (3 clients of 1024² renders, 2 workers, 2 cores): /healthz p50
    # 0.19-0.22 s at 0, 0.14 s at 2, 0.08 s at 5. A lone render is unchanged: the server idles meanwhile.
    worker_nice: int = Field(
        5, ge=0, le=19, description="how much lower the render workers' CPU priority is than the server's"
    )

    def llvmpipe_threads(self) -> int:
        # Every worker may spread its frame over all the cores: a lone request gets them all, and busy
        # workers share them (2 workers x 2 threads on 2 cores lost ~5% of 2 x 1's renders/s at saturation
        # and kept 1 x 2's single-client latency: _default_workers). Also the rtao tracer's threads. Ignored
        # by GPU drivers.
        return self.lp_num_threads or max(1, min(available_cpus(), MAX_DEFAULT_LP_THREADS))

    max_upload_bytes: int = Field(64 * 1024 * 1024, ge=1024, description="largest mesh upload")
    max_triangles: int = Field(2_000_000, ge=1)
    max_pixels: int = Field(2048 * 2048, ge=1, description="width*height of one image")
    max_side: int = Field(4096, ge=1, description="largest width or height")
    max_samples: int = Field(256, ge=1)
    max_cameras: int = Field(64, ge=1, description="cameras in one batch request")
    max_reference_rays: int = Field(1024, ge=1)

    mesh_cache_bytes: int = Field(512 * 1024 * 1024, ge=0, description="server-side mesh cache budget")
    worker_mesh_cache: int = Field(8, ge=0, description="meshes each worker keeps on its GPU")

    png_compress_level: int = Field(1, ge=0, le=9)
    embree_native: bool = Field(
        True, description="trace occlusion rays by calling Embree directly (off: through embreex only; slower)"
    )

    # Bakes (POST /v1/bakes): jobs on their own worker processes, below the render workers' priority.
    bake_workers: int = Field(1, ge=1, le=16, description="bake worker processes (bakes running at once)")
    bake_queue_size: int = Field(8, ge=0, description="bakes waiting beyond the running ones; more answer 429")
    bake_max_jobs: int = Field(64, ge=1, description="bakes remembered (finished ones are forgotten first)")
    bake_ttl_s: float = Field(3600.0, gt=0, description="how long a finished bake and its files are kept")
    bake_timeout_s: float = Field(900.0, gt=0, description="deadline of one bake from its start")
    bake_max_texture_size: int = Field(4096, ge=16, description="largest texture side")
    bake_max_samples: int = Field(1024, ge=1, description="most AO rays a texel or vertex")
    bake_max_rays: int = Field(1 << 30, ge=1, description="(texels + vertices) x samples of one bake")
    bake_result_bytes: int = Field(1 << 30, ge=0, description="files of finished bakes kept in memory")
    bake_source_bytes: int = Field(256 << 20, ge=0, description="uploaded mesh files kept for bakes by mesh_id")
    bake_nice: int = Field(
        10, ge=0, le=19, description="how much lower the bake workers' CPU priority is (> worker_nice: under renders)"
    )

    api_keys: list[str] = Field(default_factory=list, description="if set, X-API-Key must match one")
    cors_origins: list[str] = Field(default_factory=list)
    log_level: str = "info"
    log_json: bool = True


@lru_cache
def get_settings() -> Settings:
    return Settings()
