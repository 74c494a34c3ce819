"""Meshes on the GPU: vertex buffers by mesh id (bounded, least recently used out) and, for dense meshes,
their decimated levels of detail (render/lod.py), built on first need and kept with them."""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import moderngl
import numpy as np

from service.render import lod
from service.render.job import MeshData, RenderJob
from service.scene import solid
from service.scene.camera import Camera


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
    # Which leading triangles close solids (MeshData.solid): back faces the camera cannot see from outside;
    # and the vertices (on the CPU, the mesh's own array) to tell where the camera is.
    solid: solid.Solid = solid.NOT_SOLID
    vertices: np.ndarray | None = None
    # Decimated levels (render/lod.py): their arrays, built on first need, and their GPU copies by level.
    lods: lod.MeshLods | None = None
    levels: dict[int, GpuMesh] = field(default_factory=dict)
    # The buffers bound for each program that draws the mesh (the G-buffer's variants, the back layers'), by
    # program, made on first need.
    vaos: dict[int, moderngl.VertexArray] = field(default_factory=dict)
    # culled_faces' answer for the last camera: a frame asks it once a raster pass (G-buffer, two peels).
    _culled: tuple[Camera, str | None] | None = field(default=None, init=False, repr=False)

    def vao(self, prog: moderngl.Program) -> moderngl.VertexArray:
        """The mesh's buffers bound for ``prog``: positions, and normals when the program reads them."""
        vao = self.vaos.get(id(prog))
        if vao is None:
            vbo, nbo, ibo = self.buffers
            attrs = [(vbo, "3f", "in_position")] + ([(nbo, "3f", "in_normal")] if "in_normal" in prog else [])
            vao = self.vaos[id(prog)] = self.ctx.vertex_array(prog, attrs, index_buffer=ibo, index_element_size=4)
        return vao

    def culled_faces(self, cam: Camera) -> str | None:
        """Which faces of the solid part this view may cull: "back" or "front" (by winding, as the view draws
        them); None when there is no solid part, or when a view ray may begin inside a solid: a piece whose
        bounds meet the rectangle of the near plane (where the rays begin) and which the near plane cuts."""
        if self._culled is None or self._culled[0] is not cam:
            self._culled = (cam, self._culled_faces(cam))
        return self._culled[1]

    def _culled_faces(self, cam: Camera) -> str | None:
        sol = self.solid
        if not sol.winding or self.vertices is None:
            return None
        sx, sy = cam.scale
        ox, oy = cam.offset
        w = 1.0 if cam.orthographic else cam.near
        quad = np.array([[(x - ox) / sx * w, (y - oy) / sy * w, -cam.near] for x in (-1, 1) for y in (-1, 1)])
        rot, t = cam.view[:3, :3], cam.view[:3, 3]
        world = (quad - t) @ rot  # rigid view: its inverse is the transpose
        pad = 1e-6 * (1.0 + float(np.abs(world).max()))
        lo, hi = world.min(axis=0) - pad, world.max(axis=0) + pad
        meets = np.flatnonzero(np.all((sol.bounds[:, 0] <= hi) & (sol.bounds[:, 1] >= lo), axis=1))
        if len(meets):
            # A piece wholly beyond the near plane holds no ray's start (the near plane is fitted just in
            # front of the nearest vertex, so the near rectangle often touches the bounds of what it frames).
            at = np.isin(sol.vertex_piece, meets)
            depth = -(self.vertices[at] @ rot[2] + t[2])
            if depth.size and depth.min() <= cam.near:
                return None
        # A mirroring view or projection turns counter-clockwise faces clockwise on screen.
        mirror = np.linalg.det(rot) * sx * sy
        return "back" if sol.winding * mirror > 0 else "front"

    def draw(self, prog: moderngl.Program, cam: Camera, triangles: int, keep: str = "front") -> None:
        """Draw the first ``triangles`` triangles with ``prog``; of the solid part only the faces ``keep`` says
        ("front": what the view sees of a solid, for the G-buffer and the second peel; "back": where rays
        leave one, for the first peel) when culled_faces allows it: half the triangles a rasteriser shades.
        gl_PrimitiveID counts culled triangles too; a program that offsets it (u_first_triangle) is told
        where the second draw starts."""
        vao = self.vao(prog)
        cull = self.culled_faces(cam)
        solid = min(self.solid.faces, triangles) if cull else 0
        if solid:
            self.ctx.enable(moderngl.CULL_FACE)
            self.ctx.front_face = "ccw"
            self.ctx.cull_face = cull if keep == "front" else {"back": "front", "front": "back"}[cull]
            vao.render(moderngl.TRIANGLES, vertices=3 * solid)
            self.ctx.disable(moderngl.CULL_FACE)
        if triangles > solid:
            if "u_first_triangle" in prog:
                prog["u_first_triangle"].value = solid
            vao.render(moderngl.TRIANGLES, vertices=3 * (triangles - solid), first=3 * solid)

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
        gm = self._upload(data.vertices, data.normals, data.faces, int(data.hidden_faces), data.solid)
        self._gpu[job.mesh_id] = gm
        self._data[job.mesh_id] = data
        while len(self._gpu) > self.size:
            _, old = self._gpu.popitem(last=False)
            self._data.popitem(last=False)
            old.release()
        return gm

    def _upload(
        self,
        vertices: np.ndarray,
        normals: np.ndarray,
        faces: np.ndarray,
        hidden: int = 0,
        closed: solid.Solid = solid.NOT_SOLID,
    ) -> GpuMesh:
        vbo = self.ctx.buffer(np.ascontiguousarray(vertices, dtype="f4").tobytes())
        nbo = self.ctx.buffer(np.ascontiguousarray(normals, dtype="f4").tobytes())
        ibo = self.ctx.buffer(np.ascontiguousarray(faces, dtype="u4").tobytes())
        return GpuMesh(
            self.ctx, (vbo, nbo, ibo), int(faces.shape[0]), hidden, closed, vertices if closed.winding else None
        )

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
            # Decimation may open a closed mesh: a level is culled only if it is a solid itself.
            whole = gm.solid.winding and gm.solid.faces == gm.triangles
            closed = solid.find(lv.vertices, lv.faces) if whole else solid.NOT_SOLID
            gm.levels[level] = self._upload(lv.vertices, lv.normals, lv.faces, 0, closed)
        return gm.levels[level], level, density

    def release(self) -> None:
        for gm in self._gpu.values():
            gm.release()
        self._gpu.clear()
        self._data.clear()
