"""Meshes on the GPU: vertex buffers by mesh id (bounded, least recently used out) and, for dense meshes,
their decimated levels of detail (render/lod.py), built on first need and kept with them."""

from __future__ import annotations

import itertools
from collections import OrderedDict
from dataclasses import dataclass, field

import moderngl
import numpy as np

from service.render import draw_order, lod
from service.render.job import MeshData, RenderJob
from service.render.methods import METHODS
from service.scene import solid
from service.scene.camera import Camera

# The most vertices a mesh's GPU copy indexes with 16 bits: 0..65534, as 65535 is the fixed primitive
# restart index of 16-bit indices (moderngl may enable GL_PRIMITIVE_RESTART_FIXED_INDEX).
SHORT_INDICES = 0xFFFF


class RenderError(RuntimeError):
    pass


class MeshNotCached(RenderError):
    """The job named a mesh this worker no longer holds; the pool resends it with its arrays."""


def cap_buffer(ctx: moderngl.Context, closed: solid.Solid) -> moderngl.Buffer:
    return ctx.buffer(np.ascontiguousarray(closed.caps, dtype="f4").tobytes())


class OcclusionQuery:
    """One samples query per context, shared by its meshes' cap checks (GpuMesh.caps_seen): moderngl gives a
    query no release, so a query a mesh would leak a GL object each time the mesh cache evicts one."""

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        self._query: moderngl.Query | None = None

    def get(self) -> moderngl.Query:
        if self._query is None:
            self._query = self.ctx.query(samples=True)
        return self._query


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
    # Whether the faces are drawn in another order than the mesh's own (render/draw_order.py).
    reordered: bool = False
    # Decimated levels (render/lod.py): their arrays, built on first need, and their GPU copies by level.
    lods: lod.MeshLods | None = None
    levels: dict[int, GpuMesh] = field(default_factory=dict)
    # The buffers bound for each program that draws the mesh (the G-buffer's variants, the back layers'), by
    # program, made on first need.
    vaos: dict[int, moderngl.VertexArray] = field(default_factory=dict)
    # culled_faces' answer for the last camera: a frame asks it once a raster pass (G-buffer, two peels).
    _culled: tuple[Camera, str | None] | None = field(default=None, init=False, repr=False)
    # The caps of an open solid (Solid.caps) on the GPU, made on first need; and how many culled layers
    # were checked against them and in how many a cap showed (the culled faces then drawn too).
    _caps: moderngl.Buffer | None = field(default=None, init=False, repr=False)
    occlusion: OcclusionQuery | None = None  # the context's (GpuMeshes'); None: one of its own
    cap_checks: int = field(default=0, init=False)
    caps_shown: int = field(default=0, init=False)
    index_size: int = 4  # bytes an index in the index buffer (GpuMeshes._upload: 2 where the vertices allow)

    def vao(self, prog: moderngl.Program) -> moderngl.VertexArray:
        """The mesh's buffers bound for ``prog``: positions, and normals when the program reads them."""
        vao = self.vaos.get(id(prog))
        if vao is None:
            vbo, nbo, ibo = self.buffers
            attrs = [(vbo, "3f", "in_position")] + ([(nbo, "3f", "in_normal")] if "in_normal" in prog else [])
            size = self.index_size
            vao = self.vaos[id(prog)] = self.ctx.vertex_array(prog, attrs, index_buffer=ibo, index_element_size=size)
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
            # The caps lie within their loops' hulls, but are checked too: a ray that starts inside a
            # capped volume has no cap between it and a back face.
            at = np.isin(sol.vertex_piece, meets)
            points = np.concatenate([self.vertices[at], sol.caps[np.isin(sol.cap_piece, meets)].reshape(-1, 3)])
            depth = -(points @ rot[2] + t[2])
            if depth.size and depth.min() <= cam.near:
                return None
        # A mirroring view or projection turns counter-clockwise faces clockwise on screen.
        mirror = np.linalg.det(rot) * sx * sy
        return "back" if sol.winding * mirror > 0 else "front"

    def draw(self, prog: moderngl.Program, cam: Camera, triangles: int, keep: str = "front") -> bool:
        """Draw the first ``triangles`` triangles with ``prog``; of the solid part only the faces ``keep`` says
        ("front": what the view sees of a solid, for the G-buffer and the second peel; "back": where rays
        leave one, for the first peel) when culled_faces allows it: half the triangles a rasteriser shades.
        Whether faces were culled: for an open solid (Solid.capped) the layer
        is exact only if caps_seen then says no, else draw_rest completes it."""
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
            vao.render(moderngl.TRIANGLES, vertices=3 * (triangles - solid), first=3 * solid)
        return bool(solid)

    def draw_rest(self, prog: moderngl.Program, cam: Camera, triangles: int, keep: str = "front") -> None:
        """The faces draw() culled for this view (the solid part's other side), drawn over its layer within
        the caps' box on screen (where a view ray can enter a hole): the layer becomes what drawing every
        face gives (but for which of two faces at one depth wins, as when a closed solid is culled)."""
        vao = self.vao(prog)
        culled = self.culled_faces(cam)
        assert culled is not None
        flip = {"back": "front", "front": "back"}
        self.ctx.scissor = self._caps_box(cam)
        self.ctx.enable(moderngl.CULL_FACE)
        self.ctx.front_face = "ccw"
        self.ctx.cull_face = flip[culled] if keep == "front" else culled
        vao.render(moderngl.TRIANGLES, vertices=3 * min(self.solid.faces, triangles))
        self.ctx.disable(moderngl.CULL_FACE)
        self.ctx.scissor = None

    def _caps_box(self, cam: Camera) -> tuple[int, int, int, int]:
        """The pixels the caps may cover, as a scissor box (x, y, w, h), a pixel wider each way than their
        corners' projection (the GPU rounds in float32); the whole view when a corner is behind the eye
        (then a triangle's visible part is not bounded by its corners' projections)."""
        p = self.solid.caps.reshape(-1, 3).astype(np.float64)
        clip = np.c_[p, np.ones(len(p))] @ (cam.proj @ cam.view).T
        size = np.array([cam.width, cam.height])
        if np.any(clip[:, 3] <= 0):
            return 0, 0, int(size[0]), int(size[1])
        ndc = clip[:, :2] / clip[:, 3:]
        lo = np.clip(np.floor((ndc.min(axis=0) * 0.5 + 0.5) * size) - 1, 0, size).astype(int)
        hi = np.clip(np.ceil((ndc.max(axis=0) * 0.5 + 0.5) * size) + 1, 0, size).astype(int)
        return int(lo[0]), int(lo[1]), int(hi[0] - lo[0]), int(hi[1] - lo[1])

    def caps_seen(
        self, prog: moderngl.Program, cam: Camera, depth: moderngl.Renderbuffer, samplers: dict | None = None
    ) -> bool:
        """Whether any fragment of the caps (both sides) lies at or in front of the layer's ``depth`` (an
        occlusion query; nothing written): if none does, no view ray entered an open solid through a hole
        before the culled layer's surface, so culling changed nothing (scene/solid.py). ``prog`` transforms
        positions as the layer's program does (gbuffer.vert), so caps and rims meet without cracks."""
        self.cap_checks += 1
        if self._caps is None:
            self._caps = cap_buffer(self.ctx, self.solid)
        if self.occlusion is None:
            self.occlusion = OcclusionQuery(self.ctx)
        buf, query = self._caps, self.occlusion.get()
        vao = self.vaos.get(id(prog))
        if vao is None:
            vao = self.vaos[id(prog)] = self.ctx.vertex_array(prog, [(buf, "3f", "in_position")])
        prog["u_view"].write(cam.view.T.astype("f4").tobytes())
        prog["u_proj"].write(cam.proj.T.astype("f4").tobytes())
        for name, unit in (samplers or {}).items():
            if name in prog:
                prog[name].value = unit
        fbo = self.ctx.framebuffer(depth_attachment=depth)
        try:
            fbo.depth_mask = False
            fbo.use()
            ctx = self.ctx
            ctx.enable(moderngl.DEPTH_TEST)
            ctx.disable(moderngl.CULL_FACE)
            ctx.depth_func = "<="  # a cap level with the surface counts: rounding must not hide one
            with query:
                vao.render(moderngl.TRIANGLES)
            ctx.depth_func = "<"
            seen = query.samples > 0
        finally:
            fbo.release()
        self.caps_shown += seen
        return seen

    def release(self) -> None:
        if self._caps is not None:
            self._caps.release()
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
        self.occlusion = OcclusionQuery(ctx)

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
        # Reordered within the ranges the G-buffer draws apart: the solid part, the rest, occluder-only faces.
        n = int(faces.shape[0])
        cuts = sorted({0, min(closed.faces, n - hidden), n - hidden, n})
        order = draw_order.draw_order(vertices, faces, list(itertools.pairwise(cuts)))
        drawn = np.asarray(faces if order is None else faces[order])
        # The GPU copy's vertices in the order the drawn faces first use them (draw_order.vertex_order); the
        # CPU's stay as they are (culled_faces reads them by the solid's vertex numbers).
        vorder = draw_order.vertex_order(drawn, len(vertices))
        renumber = np.empty(len(vorder), dtype=np.int64)
        renumber[vorder] = np.arange(len(vorder))
        vbo = self.ctx.buffer(np.ascontiguousarray(np.asarray(vertices)[vorder], dtype="f4").tobytes())
        nbo = self.ctx.buffer(np.ascontiguousarray(np.asarray(normals)[vorder], dtype="f4").tobytes())
        # 16-bit indices where the vertices allow (a level of detail, a light mesh): the bunny's level 2
        # (22,147 vertices) drawn scissored to a pixel (vertex work, culling) took 0.90-0.94x the time of
        # 32-bit ones, its 256² G-buffer pass 0.96-0.97x (paired medians of 150 shuffled runs, 2 views;
        # its light mesh 0.98-1.00x), on llvmpipe with 2 threads, loaded 2-core AMD EPYC.
        index_size = 2 if len(vorder) <= SHORT_INDICES else 4
        ibo = self.ctx.buffer(np.ascontiguousarray(renumber[drawn], dtype=f"u{index_size}").tobytes())
        gm = GpuMesh(
            self.ctx,
            (vbo, nbo, ibo),
            n,
            hidden,
            closed,
            vertices if closed.winding else None,
            occlusion=self.occlusion,
            reordered=order is not None,
            index_size=index_size,
        )
        if closed.capped:
            gm._caps = cap_buffer(self.ctx, closed)  # with the mesh's buffers: a capped mesh holds four
        return gm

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
        if level < (lod.traced_min_level(job.ao_scale) if METHODS[job.method].raster_surface else 1):
            return gm, 0, density
        if level not in gm.levels:
            lv = gm.lods.level(level)
            # Decimation may open a closed mesh or fold a fin: a level is culled only if it is a solid
            # itself, its fins apart (solid.find_reordered: a level's face order is free).
            whole = gm.solid.winding and gm.solid.faces == gm.triangles
            faces, closed = solid.find_reordered(lv.vertices, lv.faces) if whole else (lv.faces, solid.NOT_SOLID)
            gm.levels[level] = self._upload(lv.vertices, lv.normals, faces, 0, closed)
        return gm.levels[level], level, density

    def release(self) -> None:
        for gm in self._gpu.values():
            gm.release()
        self._gpu.clear()
        self._data.clear()
