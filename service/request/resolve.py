"""Which geometry a request renders: an uploaded file (parsed once, kept by content id), a cached mesh
by id, or a built-in sample."""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass

from service.request.errors import RequestError
from service.request.mesh_cache import MeshCache
from service.request.params import RenderParams
from service.scene import normals, solid
from service.scene.mesh import Geometry, MeshError, content_id, load_mesh
from service.scene.samples import DEFAULT_SAMPLE, SampleScene, get_sample
from service.settings import Settings


@dataclass(frozen=True)
class Upload:
    """A mesh file as it arrived: its bytes and the client's file name (for the format)."""

    data: bytes
    filename: str | None = None


@dataclass
class Resolved:
    geometry: Geometry  # what is rendered: the mesh, and its ground when the request asks for one
    sample: SampleScene | None
    parse_ms: float
    base: Geometry | None = None  # the mesh without its ground (None: geometry is the mesh itself)
    hidden_faces: int = 0  # occluder-only faces at the end of geometry's (MeshData.hidden_faces)
    ground: dict | None = None  # what the ground is, for meta

    @property
    def base_geometry(self) -> Geometry:
        return self.base if self.base is not None else self.geometry


def unknown_mesh(mesh_id: str, loc: list[str | int]) -> RequestError:
    return RequestError(
        404,
        loc,
        f"mesh {mesh_id} is not cached here (never uploaded, evicted or deleted): upload it again",
        "unknown_mesh",
    )


def warm_up() -> None:
    """Compile what parsing an upload runs compiled (the crease normals, the open mesh's rims), at the
    server's start rather than in its first upload."""
    normals.warm_up()
    solid.warm_up()


async def resolve_geometry(p: RenderParams, upload: Upload | None, cache: MeshCache, s: Settings) -> Resolved:
    if upload is not None and (p.sample is not None or p.mesh_id is not None):
        raise RequestError(
            422,
            ["params", "sample" if p.sample else "mesh_id"],
            "give a mesh file or a sample/mesh_id, not both",
        )
    if p.mesh_id is not None:
        g = cache.get(p.mesh_id)
        if g is None:
            raise unknown_mesh(p.mesh_id, ["params", "mesh_id"])
        return Resolved(g, None, 0.0)
    if upload is None:
        sample = get_sample(p.sample or DEFAULT_SAMPLE)
        return Resolved(sample.geometry, sample, 0.0)
    t0 = time.perf_counter()
    g = await parse_mesh(upload, p.normals, p.crease_angle_deg, cache, s)
    return Resolved(g, None, round((time.perf_counter() - t0) * 1000, 3))


async def parse_mesh(upload: Upload, normals: str, crease: float, cache: MeshCache, s: Settings) -> Geometry:
    try:
        cached = cache.get(content_id(upload.data, upload.filename, normals, crease))
        if cached is not None:
            return cached  # the same bytes were parsed before: skip the parse
        # Parsing is CPU work in Python: a thread keeps the event loop answering meanwhile.
        g = await asyncio.to_thread(load_mesh, upload.data, upload.filename, None, normals, crease, s.max_triangles)
    except MeshError as exc:
        msg = str(exc).replace(
            f"limit of {s.max_triangles} triangles", f"limit of {s.max_triangles} triangles (SSAO_MAX_TRIANGLES)"
        )
        raise RequestError(422, ["body", "mesh"], msg, "invalid_mesh") from None
    cached = cache.get(g.mesh_id)
    if cached is not None:
        return cached
    cache.put(g)
    return g
