"""GL objects and named passes: G-buffer (+ back layer) -> AO (one pass per method) -> surface-aware
denoiser -> readback.

One Pipeline per GL context (one per worker process). Programs, the quad and the noise texture live for
the pipeline's life; mesh buffers are cached by mesh id (bounded, render/gpu_mesh.py); targets made for a
request are owned by its :class:`_Frame` and released when it ends.

The G-buffer's texel format is a hook (:class:`GBufferFormat`): the service uses the packed RGBA8 of
shaders/packing.glsl; a benchmark swaps in a float one to measure what the packing costs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import moderngl
import numpy as np

from service.render import gl_passes, packing, screen_box
from service.render import methods as m
from service.render.gl_passes import set_uniforms as _set_uniforms
from service.render.gl_passes import variant_defines
from service.render.gpu_mesh import GpuMesh, GpuMeshes, RenderError
from service.render.job import MeshData, RasterSurface, RenderJob, RenderResult
from service.render.shaders import INCLUDES, read_shader

# Clear value of the G-buffer: normal (0,0) and depth code 65535, i.e. texel (128,128,255,255).
_CLEAR = (128 / 255, 128 / 255, 1.0, 1.0)
# The G-buffer pass's optional targets (shaders/gbuffer.frag): only those a frame asks for are attached, at
# consecutive locations after the packed G-buffer's. A dummy target, written 0, cost rtao's G-buffer (then
# the triangle index only) a face target and its half-resolution downsample. (name, components, dtype)
GBUFFER_TARGETS = (("face", 2, "f1"), ("surface", 2, "f4"), ("raster", 2, "u4"))


def create_context() -> moderngl.Context:
    """Headless EGL context: llvmpipe here, the vendor's driver on a GPU host, same code."""
    return moderngl.create_context(standalone=True, backend="egl", require=330)


@dataclass(frozen=True)
class GBufferFormat:
    """The G-buffer's texel: how its target is made, which packing.glsl the shaders include, and how a
    readback becomes the packed (H, W, 4) uint8 G-buffer the outputs are decoded from (row 0 at the top)."""

    name: str
    dtype: str = "f1"  # moderngl texture dtype, 4 components
    packing_source: Callable[[], str] | None = None  # replaces packing.glsl; None = the service's own
    to_packed: Callable[[np.ndarray, RenderJob], np.ndarray] | None = None  # None: the readback is packed

    def decode(self, raw: bytes, job: RenderJob) -> np.ndarray:
        cam = job.camera
        if self.to_packed is None:
            return np.frombuffer(raw, dtype=np.uint8).reshape(cam.height, cam.width, 4)[::-1].copy()
        texels = np.frombuffer(raw, dtype=_NUMPY_DTYPES[self.dtype])
        return self.to_packed(texels.reshape(cam.height, cam.width, 4)[::-1], job)


PACKED = GBufferFormat("rgba8")
_NUMPY_DTYPES = {"f1": np.uint8, "f2": np.float16, "f4": np.float32}


@dataclass
class _Frame:
    """One render's GL objects (released together) and its per-pass timings."""

    ctx: moderngl.Context
    owned: list[Any] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    t0: float = field(default_factory=time.perf_counter)
    gbuffer: np.ndarray | None = None  # the G-buffer once read back (a CPU method's pass reads it first)
    rays: int = 0  # AO rays a CPU method traced
    level: int = 0  # the level of detail the G-buffer was drawn from (lod.py; 0 the mesh itself)
    gtex: Any = None  # the G-buffer's texture, read back into ``gbuffer`` once drawn
    spans: screen_box.Spans | None = None  # where its surface lies: what the passes after it shade

    def own(self, obj: Any) -> Any:
        self.owned.append(obj)
        return obj

    def texture(self, size: tuple[int, int], components: int, dtype: str = "f1") -> moderngl.Texture:
        tex = self.own(self.ctx.texture(size, components, dtype=dtype))
        tex.filter = (moderngl.NEAREST, moderngl.NEAREST)  # packed data: never mix bytes of neighbours
        return tex

    def lap(self, name: str) -> None:
        self.ctx.finish()  # GL is asynchronous: time a pass only once it has really run
        t1 = time.perf_counter()
        self.timings[name] = round(self.timings.get(name, 0.0) + (t1 - self.t0) * 1000, 3)  # a stage may recur
        self.t0 = t1

    def release(self) -> None:
        for obj in reversed(self.owned):
            obj.release()
        self.owned.clear()


class Pipeline:
    screen_boxes = True  # the passes after the G-buffer shade its surface's spans only (render/screen_box.py)

    def __init__(self, ctx: moderngl.Context, mesh_cache_size: int = 8, gbuffer_format: GBufferFormat = PACKED) -> None:
        self.ctx = ctx
        self.gbuffer_format = gbuffer_format
        # GL 4.2's image stores let the denoiser compute two pixels a fragment at any step (gl_passes:
        # stored_pairs) and the half-resolution upsample four; a 3.3 context runs a pixel a fragment instead.
        self.image_stores = ctx.version_code >= 420
        self.owns_context = False  # open_renderer's pipelines release their context with themselves
        for name in INCLUDES:
            ctx.includes[name] = read_shader(name)
        if gbuffer_format.packing_source is not None:
            ctx.includes["packing.glsl"] = gbuffer_format.packing_source()
        # Every program by its source and compile-time constants, on first use (variant_defines: the projection
        # and normal encoding are compiled in, not uniforms), and the full-screen quad bound to each
        # full-screen one.
        self._programs: dict[tuple[str, str, bool, str], moderngl.Program] = {}
        quad = np.array([-1, -1, 1, -1, -1, 1, 1, 1], dtype="f4")
        self._quad = ctx.buffer(quad.tobytes())
        self._quad_vaos: dict[int, moderngl.VertexArray] = {}
        self._back_prog = self._cached("gbuffer.vert", "gbuffer_back.frag")
        self._back2_prog = self._cached("gbuffer.vert", "gbuffer_back.frag", defines="#define SECOND 1\n")
        # Open solids' caps (GpuMesh.caps_seen): after the G-buffer, the back layer, the second peel.
        self._cap_progs = [self._cached("gbuffer.vert", "cap.frag", defines=f"#define PEEL {k}\n") for k in range(3)]
        self._downsample_progs = {
            integer: self._cached("fullscreen.vert", "downsample.frag", defines="#define INTEGER 1\n" * integer)
            for integer in (False, True)
        }
        # The methods' passes for the common case (perspective, camera-space normals), compiled and checked
        # at start-up: a shader that fails to compile fails here, not in a client's request.
        self._ao_progs: dict[str, moderngl.Program] = {
            name: self._ao_program(name, False, False, "camera") for name, meth in m.METHODS.items() if meth.shader
        }
        check_method_uniforms(self._ao_progs)
        gl_passes.upsample_programs(self)
        noise = m.noise_tile()
        self._noise = ctx.texture((noise.shape[1], noise.shape[0]), 4, noise.tobytes(), dtype="f1")
        self._noise.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._noise.repeat_x = self._noise.repeat_y = False
        self._kernels: dict[tuple[str, int], bytes] = {}
        self.meshes = GpuMeshes(ctx, mesh_cache_size)
        self.mesh_cache_size = mesh_cache_size
        # CPU-side AO methods (rtao, reference) register here: (job, gbuffer, mesh, raster) -> (H,W) float
        # AO (or AO and bent normals); raster is the rasterised surface (job.RasterSurface) for a
        # method that asks for it (Method.raster_surface), None when it did not or a level of detail was drawn.
        self.cpu_methods: dict[str, Callable[..., Any]] = {}
        self.prefetch_tracer: Callable[[RenderJob, MeshData | None], None] = lambda job, mesh: None  # cpu_methods'

    # -- set-up ---------------------------------------------------------------------------------------
    def _program(
        self, vert: str, frag: str, bent: bool = False, defines: str = "", version: str = ""
    ) -> moderngl.Program:
        source = read_shader(frag)
        if bent:  # the variant that also writes bent normals (see the shaders' BENT sections)
            defines = "#define BENT 1\n" + defines
        if defines or version:
            first, _, rest = source.partition("\n")  # after the #version line (``version`` replaces it)
            source = f"{version or first}\n{defines}{rest}"
        return self.ctx.program(vertex_shader=read_shader(vert), fragment_shader=source)

    def _cached(
        self, vert: str, frag: str, bent: bool = False, defines: str = "", version: str = ""
    ) -> moderngl.Program:
        """The program of these sources and constants (and, given, another #version line for the fragment
        shader), compiled on first use; a full-screen pass's comes with its quad."""
        key = (vert, frag, bent, defines + version)
        prog = self._programs.get(key)
        if prog is None:
            prog = self._programs[key] = self._program(vert, frag, bent, defines, version)
            if vert == "fullscreen.vert":
                self._quad_vaos[id(prog)] = self.ctx.vertex_array(prog, [(self._quad, "2f", "in_ndc")])
        return prog

    def _gbuffer_program(self, orthographic: bool, encoding: str, wanted: frozenset[str]) -> moderngl.Program:
        """The G-buffer variant for the projection, normal encoding and targets ``wanted``, each at its
        location among them (GBUFFER_TARGETS' order, from 1)."""
        names = [name for name, _, _ in GBUFFER_TARGETS if name in wanted]
        targets = "".join(f"#define WANT_{name.upper()} {names.index(name) + 1}\n" for name in names)
        return self._cached("gbuffer.vert", "gbuffer.frag", defines=variant_defines(orthographic, encoding) + targets)

    def _ao_program(self, name: str, bent: bool, orthographic: bool, encoding: str) -> moderngl.Program:
        """A method's AO pass for the projection and normal encoding; with ``bent``, the variant that also
        writes bent normals."""
        meth = m.METHODS[name]
        assert meth.shader is not None
        defines = _method_defines(meth) + variant_defines(orthographic, encoding)
        return self._cached("fullscreen.vert", meth.shader, bent, defines)

    def guide_dtype(self, job: RenderJob) -> str:
        """The guided AO texel's format (4 components, shaders/blur.frag): RGBA16 UNORM holds the 16-bit depth
        code, the normal bytes and AO finer than 8 bits; float AO and a float G-buffer keep their floats."""
        return "f4" if job.ao_float or self.gbuffer_format.dtype != "f1" else "nu2"

    @property
    def renderer(self) -> str:
        with self.ctx:
            return str(self.ctx.info.get("GL_RENDERER", "unknown"))

    def cached_meshes(self) -> list[str]:
        return self.meshes.ids()

    def mesh_data(self, mesh_id: str) -> MeshData | None:
        return self.meshes.data(mesh_id)

    def _kernel(self, method: str, samples: int) -> bytes:
        key = (method, samples)
        if key not in self._kernels:
            self._kernels[key] = m.hemisphere_kernel(samples).tobytes()
        return self._kernels[key]

    # -- a frame --------------------------------------------------------------------------------------
    def render(self, job: RenderJob) -> RenderResult:
        # Make this pipeline's context current for the frame (and restore the previous one after): a
        # thread may hold several contexts, e.g. the CLI's in-process renderer beside another, and GL calls
        # go to whichever is current.
        with self.ctx:
            frame = _Frame(self.ctx)
            try:
                return self._render(job, frame)
            finally:
                frame.release()

    def _render(self, job: RenderJob, frame: _Frame) -> RenderResult:
        uploaded = job.mesh_id not in self.meshes
        gm = self.meshes.get(job)
        self.prefetch_tracer(job, self.meshes.data(job.mesh_id))  # Embree's BVH beside the raster passes
        frame.lap("upload")
        built = len(gm.levels)
        draw, level, density = self.meshes.level(job, gm)
        frame.level = level
        if len(gm.levels) != built:
            frame.lap("lod")  # a level built for this view: decimation and upload, once per mesh and level
        gtex, extra = self._gbuffer_pass(job, draw, frame, level)
        surf = extra.get("surface")
        frame.lap("gbuffer")
        frame.gtex, frame.gbuffer = gtex, self.gbuffer_format.decode(gtex.read(alignment=1), job)
        if self.screen_boxes and self.gbuffer_format is PACKED:
            frame.spans = screen_box.of_gbuffer(frame.gbuffer)
        frame.lap("gbuffer_readback")
        ao_tex = bent_tex = None
        if job.needs_ao and job.ao_scale < 1:
            ao_tex, bent_tex = self._half_resolution_ao(job, draw, gtex, extra, frame)
        elif job.needs_ao:
            if m.METHODS[job.method].back_layer:
                extra.update(self._back_pass(job, draw, gtex, frame))
                frame.lap("back")
            ao_tex, bent_tex = self._ao_pass(job, gtex, frame, extra)
            frame.lap("ao")
            if job.blur:
                ao_tex, bent_tex = self._blur_pass(job, ao_tex, bent_tex, frame, blocks=True)
                frame.lap("blur")
        gbuf = frame.gbuffer
        h, w = gbuf.shape[:2]
        ao = bent = surface = None
        if ao_tex is not None and "ao" in job.outputs:
            ao = gl_passes.read_ao(ao_tex, w, h, job.ao_float)
        if bent_tex is not None:
            texels = np.frombuffer(bent_tex.read(alignment=1), dtype=np.float16).reshape(h, w, 4)
            bent = texels[::-1, :, :3].astype(np.float32)
        if surf is not None:
            surface = np.frombuffer(surf.read(alignment=1), dtype=np.float32).reshape(h, w, 2)[::-1].copy()
        frame.lap("readback")
        cam = job.camera
        to_eye = None
        if job.normal_encoding == "view":
            to_eye = packing.pixel_to_eye(cam.width, cam.height, cam.scale, cam.offset, cam.orthographic)
        depth = position = None
        if surface is not None:
            hidden = surface[..., 1] > 0.5
            if hidden.any():  # occluder-only geometry shaded the AO; no output shows it
                gbuf[hidden] = packing.BACKGROUND_TEXEL
                surface[hidden] = 0.0
                if ao is not None:
                    ao[hidden] = 1.0 if job.ao_float else 255
                if bent is not None:
                    bent[hidden] = 0.0
            if job.float_depth:
                depth = np.ascontiguousarray(surface[..., 0])
                if "position" in job.outputs:
                    position = packing.world_positions(depth, cam)
        return RenderResult(
            gbuffer=gbuf,
            ao=ao,
            timings_ms=frame.timings,
            mesh_uploaded=uploaded,
            to_eye=to_eye,
            depth=depth,
            position=position,
            bent=bent,
            lod_level=level,
            lod_triangles=draw.triangles,
            pixels_per_triangle=density,
            rays_traced=frame.rays,
        )

    def _gbuffer_pass(
        self, job: RenderJob, gm: GpuMesh, frame: _Frame, level: int = 0
    ) -> tuple[moderngl.Texture, dict[str, moderngl.Texture]]:
        """Rasterise the mesh into the G-buffer: normal and linear depth per pixel. The same draw also
        writes, when asked for (GBUFFER_TARGETS): "surface", a float target (view depth in world units,
        which geometry: 0 the mesh, 1 occluder-only; 0 where nothing was drawn) for float depth or a mesh
        with occluder-only faces; "face", the triangle's own normal, for a method that casts about it;
        "raster", the float depth and that normal (job.RasterSurface), for one that traces from the
        rasterised surface (Method.raster_surface), but not from a level of detail: its surface is not the
        traced mesh's."""
        cam = job.camera
        w, h = cam.width, cam.height
        ctx = self.ctx
        meth = m.METHODS[job.method]
        gtex = frame.texture((w, h), 4, self.gbuffer_format.dtype)
        raster = job.needs_ao and meth.raster_surface and level == 0
        wanted = {
            "face": job.needs_ao and meth.face_normals,
            "surface": job.float_depth or bool(gm.hidden),
            "raster": raster,
        }
        extra = {name: frame.texture((w, h), comps, dtype) for name, comps, dtype in GBUFFER_TARGETS if wanted[name]}
        depth = frame.own(ctx.depth_renderbuffer((w, h)))
        gfbo = frame.own(ctx.framebuffer([gtex, *extra.values()], depth))
        surf = extra.get("surface")
        ctx.viewport = (0, 0, w, h)
        gfbo.clear(*_CLEAR, depth=1.0)
        if surf is not None:
            # fbo.clear gives every attachment the same colour: the surface target is cleared to 0 alone.
            frame.own(ctx.framebuffer([surf])).clear(0.0, 0.0, 0.0, 0.0)
        gfbo.use()
        ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)
        ctx.enable(moderngl.DEPTH_TEST)
        prog = self._gbuffer_program(
            cam.orthographic, job.normal_encoding, frozenset(k for k, v in wanted.items() if v)
        )
        vao = gm.vao(prog)
        prog["u_view"].write(cam.view.T.astype("f4").tobytes())
        prog["u_proj"].write(cam.proj.T.astype("f4").tobytes())
        _set_uniforms(
            prog,
            {
                "u_far": cam.far,
                "u_size": (float(w), float(h)),
                "u_ndc_scale": cam.scale,
                "u_ndc_offset": cam.offset,
                "u_object": 0,
            },
        )
        if cam.visible:
            seen = gm.triangles - gm.hidden
            # Closed meshes seen from outside: their back faces are hidden behind their front faces
            # (scene/solid.py); the triangle target is unchanged.
            culled = gm.draw(prog, cam, seen)
            if gm.hidden:
                # One-sided: wound so (v1-v0)x(v2-v0) is its normal, i.e. counter-clockwise seen from the
                # side it faces; from behind (an invisible floor seen from below) it must hide nothing.
                _set_uniforms(prog, {"u_object": 1})
                ctx.enable(moderngl.CULL_FACE)
                ctx.front_face, ctx.cull_face = "ccw", "back"
                vao.render(moderngl.TRIANGLES, vertices=3 * gm.hidden, first=3 * seen)
                ctx.disable(moderngl.CULL_FACE)
            # An open solid: exact unless a view ray entered through a hole in front of the picture; then
            # the culled faces are drawn too, where the caps are.
            if culled and gm.solid.capped and gm.caps_seen(self._cap_progs[0], cam, depth):
                gfbo.use()
                _set_uniforms(prog, {"u_object": 0})
                gm.draw_rest(prog, cam, seen)
        ctx.disable(moderngl.DEPTH_TEST)
        return gtex, extra

    def _back_pass(
        self, job: RenderJob, draw: GpuMesh, gtex: moderngl.Texture, frame: _Frame
    ) -> dict[str, moderngl.Texture]:
        return gl_passes.back_layers(self, job, draw, gtex, frame)

    def _blur_pass(
        self,
        job: RenderJob,
        ao_tex: moderngl.Texture,
        bent_tex: moderngl.Texture | None,
        frame: _Frame,
        blocks: bool = False,
        guided: bool = False,
    ) -> tuple[moderngl.Texture, moderngl.Texture | None]:
        # (The denoiser reads the AO pass's guided texels, not the G-buffer: gl_passes.denoise.)
        return gl_passes.denoise(self, job, ao_tex, bent_tex, frame, blocks, guided)

    def _ao_pass(
        self, job: RenderJob, gtex: moderngl.Texture, frame: _Frame, extra: dict[str, moderngl.Texture]
    ) -> tuple[moderngl.Texture, moderngl.Texture | None]:
        """AO (and bent normals when asked for) from the G-buffer: the method's fragment shader, or a CPU
        method on the read-back G-buffer. AO is 8-bit, or float32 for 16-bit and float outputs; where the
        denoiser follows, the guided texel it reads instead (AO beside depth and normal: guide_dtype); bent
        normals RGBA16F (camera-space xyz, not normalised)."""
        cam = job.camera
        w, h = cam.width, cam.height
        meth = m.METHODS[job.method]
        if job.blur:  # the denoiser reads AO beside its guide, one texel a tap (packing.glsl: guided_ao)
            out = frame.texture((w, h), 4, self.guide_dtype(job))
        else:
            out = frame.texture((w, h), 1, "f4" if job.ao_float else "f1")
        bent = frame.texture((w, h), 4, "f2") if job.bent_normal else None
        if meth.shader is None:
            # CPU method: reads the G-buffer back (once: the outputs reuse it), computes AO, uploads it for
            # the shared blur.
            same = gtex is frame.gtex  # the frame's own G-buffer, read back already (else a half one)
            gbuf = frame.gbuffer = frame.gbuffer if same else self.gbuffer_format.decode(gtex.read(alignment=1), job)
            fn = self.cpu_methods.get(job.method)
            if fn is None:
                raise RenderError(f"method {job.method!r} is not available in this worker")
            raster = None
            if meth.raster_surface and "raster" in extra:
                texels = np.frombuffer(extra["raster"].read(alignment=1), dtype=np.uint32).reshape(h, w, 2)
                raster = RasterSurface(np.ascontiguousarray(texels[::-1]))
            frame.lap("gbuffer_readback")
            got = fn(job, gbuf, self.mesh_data(job.mesh_id), raster, frame.level)
            ao, bent_cpu, frame.rays = got.ao, got.bent, got.rays
            if job.blur:
                guide = gbuf if got.guide is None else got.guide
                out.write(packing.guided(ao[::-1], guide[::-1], out.dtype).tobytes(), alignment=1)
            elif job.ao_float:
                out.write(np.ascontiguousarray(ao[::-1], dtype=np.float32).tobytes(), alignment=1)
            else:
                code = np.clip(np.floor(ao[::-1] * 255 + 0.5), 0, 255).astype(np.uint8)
                out.write(np.ascontiguousarray(code).tobytes(), alignment=1)
            if bent is not None:
                if bent_cpu is None:
                    raise RenderError(f"method {job.method!r} gave no bent normals")
                texels = np.zeros((h, w, 4), dtype=np.float16)
                texels[..., :3] = bent_cpu[::-1]
                bent.write(texels.tobytes(), alignment=1)
            return out, bent
        spans = screen_box.on_grid(frame.spans, (w, h))
        background = screen_box.GUIDED_BACKGROUND if job.blur else screen_box.AO_BACKGROUND
        screen_box.fill(frame, spans, (out, background), (bent, screen_box.BENT_BACKGROUND))
        fbo = frame.own(self.ctx.framebuffer([out] if bent is None else [out, bent]))
        fbo.use()
        prog = self._ao_program(job.method, bent is not None, cam.orthographic, job.normal_encoding)
        gtex.use(0)
        self._noise.use(1)
        if "back" in extra:
            extra["back"].use(2)
        if "face" in extra:
            extra["face"].use(3)
        if "back2" in extra:
            extra["back2"].use(4)
        # Against the common variant: another may lose a uniform that only its folded-away branch read.
        unknown = [k for k in job.params if f"u_{k}" not in self._ao_progs[job.method]]
        if unknown:  # a misspelt parameter must not silently do nothing
            raise RenderError(f"method {job.method!r} has no parameter {', '.join(map(repr, unknown))}")
        uniforms: dict[str, Any] = {
            "u_gbuffer": 0,
            "u_noise": 1,
            "u_back": 2,
            "u_face": 3,
            "u_back2": 4,
            "u_samples": job.samples,
            "u_radius": job.radius,
            "u_far": cam.far,
            "u_ndc_scale": cam.scale,
            "u_ndc_offset": cam.offset,
            **{f"u_{k}": v for k, v in {**meth.params, **job.params}.items()},
        }
        _set_uniforms(prog, uniforms)
        if "u_kernel" in prog:
            kernel = self._kernel(job.method, meth.rays(job.samples))  # one direction a ray
            prog["u_kernel"].write(kernel + bytes(prog["u_kernel"].array_length * 12 - len(kernel)))
        screen_box.draw(self.ctx, self._quad_vaos[id(prog)], spans)
        return out, bent

    def _half_resolution_ao(
        self,
        job: RenderJob,
        draw: GpuMesh,
        gtex: moderngl.Texture,
        extra: dict[str, moderngl.Texture],
        frame: _Frame,
    ) -> tuple[moderngl.Texture, moderngl.Texture | None]:
        return gl_passes.half_resolution_ao(self, job, draw, gtex, extra, frame)

    def release(self) -> None:
        with self.ctx:
            self.meshes.release()
        if self.owns_context:
            self.ctx.release()

    def __enter__(self) -> Pipeline:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def check_method_uniforms(programs: dict[str, moderngl.Program]) -> None:
    """Every tuned parameter of a shader method must reach a uniform (``u_<name>``): the compiler drops
    uniforms a shader does not use, and a parameter with no uniform would be silently ignored."""
    for name, prog in programs.items():
        missing = [k for k in m.METHODS[name].params if f"u_{k}" not in prog]
        if missing:
            raise RenderError(f"{m.METHODS[name].shader} uses no uniform for parameter(s) {missing} of {name!r}")


def _method_defines(meth: m.Method) -> str:
    return "".join(f"#define {k} {v}\n" for k, v in meth.defines)
