"""Meshes on the GPU: vertex buffers by mesh id (bounded, least recently used out) and, for dense meshes,
their decimated levels of detail (render/lod.py), built on first need and kept with them."""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import moderngl
import numpy as np

from service.render import lod
from service.render.job import MeshData, RenderJob


class RenderError(RuntimeError):
    pass


class MeshNotCached(RenderError):
    """The job named a mesh this worker no longer holds; the pool resends it with its arrays."""


@dataclass
class GpuMesh:
    ctx: moderngl.Context
    buffers: tuple[moderngl.Buffer, ...]  # positions, normals, indices
    triangles: int
    hidden: int = 0  # the last `hidden` triangles are occluder-only (MeshData.hidden_faces)
    # Decimated levels (render/lod.py): their arrays, built on first need, and their GPU copies by level.
    lods: lod.MeshLods | None = None
    levels: dict[int, GpuMesh] = field(default_factory=dict)
    # The buffers bound for each program that draws the mesh (the G-buffer's variants, the back layers'), by
    # program, made on first need.
    vaos: dict[int, moderngl.VertexArray] = field(default_factory=dict)

    def vao(self, prog: moderngl.Program) -> moderngl.VertexArray:
        """The mesh's buffers bound for ``prog``: positions, and normals when the program reads them."""
        vao = self.vaos.get(id(prog))
        if vao is None:
            vbo, nbo, ibo = self.buffers
            attrs = [(vbo, "3f", "in_position")] + ([(nbo, "3f", "in_normal")] if "in_normal" in prog else [])
            vao = self.vaos[id(prog)] = self.ctx.vertex_array(prog, attrs, index_buffer=ibo, index_element_size=4)
        return vao

    def release(self) -> None:
        for vao in self.vaos.values():
            vao.release()
        self.vaos.clear()
        for b in self.buffers:
            b.release()
        for level in self.levels.values():
            level.release()


class GpuMeshes:
    """The meshes of one context."""

    def __init__(self, ctx: moderngl.Context, size: int) -> None:
        self.ctx, self.size = ctx, max(int(size), 1)
        self._gpu: OrderedDict[str, GpuMesh] = OrderedDict()
        self._data: OrderedDict[str, MeshData] = OrderedDict()

    def __contains__(self, mesh_id: str) -> bool:
        return mesh_id in self._gpu

    def ids(self) -> list[str]:
        return list(self._gpu)

    def data(self, mesh_id: str) -> MeshData | None:
        return self._data.get(mesh_id)

    def get(self, job: RenderJob) -> GpuMesh:
        cached = self._gpu.get(job.mesh_id)
        if cached is not None:
            self._gpu.move_to_end(job.mesh_id)
            self._data.move_to_end(job.mesh_id)
            return cached
        if job.mesh is None:
            raise MeshNotCached(job.mesh_id)
        data = job.mesh
        gm = self._upload(data.vertices, data.normals, data.faces, int(data.hidden_faces))
        self._gpu[job.mesh_id] = gm
        self._data[job.mesh_id] = data
        while len(self._gpu) > self.size:
            _, old = self._gpu.popitem(last=False)
            self._data.popitem(last=False)
            old.release()
        return gm

    def _upload(self, vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray, hidden: int = 0) -> GpuMesh:
        vbo = self.ctx.buffer(np.ascontiguousarray(vertices, dtype="f4").tobytes())
        nbo = self.ctx.buffer(np.ascontiguousarray(normals, dtype="f4").tobytes())
        ibo = self.ctx.buffer(np.ascontiguousarray(faces, dtype="u4").tobytes())
        return GpuMesh(self.ctx, (vbo, nbo, ibo), int(faces.shape[0]), hidden)

    def level(self, job: RenderJob, gm: GpuMesh) -> tuple[GpuMesh, int, float]:
        """The mesh to rasterise for this view (render/lod.py), its level and the full mesh's estimated
        pixels per triangle in this view (nan when not estimated)."""
        if not job.lod or not job.camera.visible or gm.hidden:
            # (Occluder-only faces close the face list: a decimated copy would mix them with the mesh's.)
            return gm, 0, float("nan")
        if gm.lods is None:
            data = self._data[job.mesh_id]
            gm.lods = lod.MeshLods(data.vertices, data.faces)
        level, density = lod.choose_level(gm.lods, job.camera)
        if level == 0:
            return gm, 0, density
        if level not in gm.levels:
            lv = gm.lods.level(level)
            gm.levels[level] = self._upload(lv.vertices, lv.normals, lv.faces)
        return gm.levels[level], level, density

    def release(self) -> None:
        for gm in self._gpu.values():
            gm.release()
        self._gpu.clear()
        self._data.clear()
