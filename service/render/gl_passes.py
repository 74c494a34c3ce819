"""The passes the pipeline adds around its AO pass, on its programs and frame: the surface-aware denoiser
(shaders/blur.frag; its filters: service/render/filters.py, their NumPy twin: denoise.py), the back layer
(shaders/gbuffer_back.frag, for ssrt) and half-resolution AO (shaders/downsample.frag, upsample.frag; twin:
service/render/upsample.py). Kept apart from pipeline.py for its size; GL only."""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Any

import moderngl
import numpy as np

from service.render import filters, screen_box, upsample
from service.render import methods as m
from service.render.denoise import reach_texels
from service.render.gpu_mesh import GpuMesh
from service.render.job import RenderJob
from service.render.packing import DEPTH_LEVELS
from service.render.screen_box import AO_BACKGROUND, BENT_BACKGROUND, GUIDED_BACKGROUND

# VIEW_ENCODING of every program (shaders/packing.glsl: gbuffer_normal).
NORMAL_ENCODING_CODES = {"camera": 0, "view": 1}


def variant_defines(orthographic: bool, encoding: str) -> str:
    """The projection and normal encoding as compile-time constants (shaders/packing.glsl): llvmpipe runs
    both sides of a branch on a uniform, and the passes rebuild positions and normals per sample (the
    uniforms cost ssrt's pass 27%, the hemisphere's 14% at 512² on llvmpipe)."""
    return f"#define ORTHOGRAPHIC {int(orthographic)}\n#define VIEW_ENCODING {NORMAL_ENCODING_CODES[encoding]}\n"


def set_uniforms(prog: moderngl.Program, values: dict[str, Any]) -> None:
    for name, value in values.items():
        if name in prog:  # the frame's common uniforms: a pass need not use them all
            prog[name].value = value


def blur_program(
    pl: Any,
    f: filters.Filter,
    orthographic: bool,
    encoding: str,
    bent: bool,
    guide_out: bool,
    blocks: int = 0,
    out_format: str = "",
) -> moderngl.Program:
    defines = blur_defines(f, orthographic, encoding) + f"#define GUIDE_OUT {int(guide_out)}\n#define BLOCKS {blocks}\n"
    if blocks == STORED_PAIRS:  # image stores: GLSL 4.20, and the image's format
        defines += f"#define OUT_FORMAT {out_format}\n"
        return pl._cached("fullscreen.vert", "blur.frag", bent, defines, "#version 420 core")
    return pl._cached("fullscreen.vert", "blur.frag", bent, defines)


# blur.frag's BLOCKS 3: two pixels a fragment at any step, each stored where it lies (GL 4.2 image stores).
STORED_PAIRS = 3
# The image format of each texture a pass may write (dtype, components) -> GLSL layout qualifier.
IMAGE_FORMATS = {("nu2", 4): "rgba16", ("f4", 4): "rgba32f", ("f1", 1): "r8", ("f4", 1): "r32f"}


def contiguous(f: filters.Filter) -> bool:
    """Whether the filter's taps are a run -k .. k, what blur.frag's blocked passes and stored pairs read."""
    k = len(f.offsets) // 2
    return f.offsets == tuple(range(-k, k + 1))


def blocked(f: filters.Filter, bent: bool) -> bool:
    """Whether the filter runs as blur.frag's blocked passes (BLOCKS 1 and 2): one step-1 iteration of a
    contiguous run of taps without bent normals (the blur's usual schedule); otherwise a pixel a fragment."""
    return not bent and f.steps == (1,) and contiguous(f)


def read_ao(tex: moderngl.Texture, width: int, height: int, ao_float: bool) -> np.ndarray:
    """(H, W) AO from the denoiser's last target, row 0 at the top: one texel a pixel, or (BLOCKS 2) one
    texel a 2x2 block (x, y), (x+1, y), (x, y+1), (x+1, y+1), GL's rows bottom-up."""
    dtype = np.float32 if ao_float else np.uint8
    texels = np.frombuffer(tex.read(alignment=1), dtype=dtype)
    if tex.components == 1:
        return texels.reshape(height, width)[::-1].copy()
    bw, bh = tex.size
    full = texels.reshape(bh, bw, 2, 2).transpose(0, 2, 1, 3).reshape(2 * bh, 2 * bw)
    return full[:height, :width][::-1].copy()


def back_layer(
    pl: Any,
    job: RenderJob,
    draw: GpuMesh,
    gtex: moderngl.Texture,
    frame: Any,
    behind: moderngl.Texture | None = None,
) -> moderngl.Texture:
    """The back layer (shaders/gbuffer_back.frag): the nearest surface behind the G-buffer's, 16 bits; or,
    given that layer as ``behind``, the nearest surface behind it (the second peel: where the next solid
    along the ray begins). All the drawn faces, occluder-only ones included (a floor that occludes has a
    back too)."""
    ctx = pl.ctx
    cam = job.camera
    w, h = cam.width, cam.height
    back = frame.texture((w, h), 2)
    depth = frame.own(ctx.depth_renderbuffer((w, h)))
    fbo = frame.own(ctx.framebuffer([back], depth))
    fbo.use()
    ctx.enable(moderngl.DEPTH_TEST)
    fbo.clear(1.0, 1.0, 0.0, 0.0, depth=1.0)  # code 65535: nothing behind
    prog = pl._back_prog if behind is None else pl._back2_prog
    prog["u_view"].write(cam.view.T.astype("f4").tobytes())
    prog["u_proj"].write(cam.proj.T.astype("f4").tobytes())
    set_uniforms(prog, {"u_far": cam.far, "u_gbuffer": 0, "u_behind": 1})
    gtex.use(0)
    if behind is not None:
        behind.use(1)
    if cam.visible:
        # Closed meshes seen from outside (scene/solid.py): the first peel is where the ray leaves the solid
        # it entered, a back face; the second where it enters the next one, a front face. An open solid's
        # peel is as exact as a closed one's unless a ray met a cap in front of the peeled surface: then the
        # culled faces are drawn too, where the caps are.
        keep = "back" if behind is None else "front"
        cap_prog = pl._cap_progs[1 if behind is None else 2]
        culled = draw.draw(prog, cam, draw.triangles, keep)
        if culled and draw.solid.capped and draw.caps_seen(cap_prog, cam, depth, {"u_gbuffer": 0, "u_behind": 1}):
            fbo.use()
            draw.draw_rest(prog, cam, draw.triangles, keep)
    ctx.disable(moderngl.DEPTH_TEST)
    return back


def back_layers(pl: Any, job: RenderJob, draw: GpuMesh, gtex: moderngl.Texture, frame: Any) -> dict:
    """The layers the job's method reads behind the G-buffer: "back" and, for a second peel, "back2"."""
    meth = m.METHODS[job.method]
    out: dict[str, moderngl.Texture] = {}
    if meth.back_layer:
        out["back"] = back_layer(pl, job, draw, gtex, frame)
        if meth.second_peel:
            out["back2"] = back_layer(pl, job, draw, gtex, frame, out["back"])
    return out


def denoise(
    pl: Any,
    job: RenderJob,
    ao_tex: moderngl.Texture,
    bent_tex: moderngl.Texture | None,
    frame: Any,
    blocks: bool = False,
    guided: bool = False,
) -> tuple[moderngl.Texture, moderngl.Texture | None]:
    """The method's denoiser (service/render/filters.py): its passes of blur.frag on the AO pass's guided
    texels (AO beside the G-buffer's depth and normal, one fetch a tap); bent normals, when there are,
    averaged in the same passes with the same weights. Between passes the guided texel again (RGBA16, or
    RGBA32F for float AO); the last pass writes AO alone, 8-bit or float32, or with ``guided`` the guided
    texel too (for the half-resolution upsample). With ``blocks`` (the caller reads the result with
    :func:`read_ao`) the usual blur runs blocked: 2x2 pixels a texel."""
    cam = job.camera
    w, h = ao_tex.size
    meth = m.METHODS[job.method]
    f = filters.FILTERS[meth.denoiser].for_resolution(job.ao_scale).for_depth_step(cam.far / DEPTH_LEVELS, job.radius)
    if f.narrow:  # (the G-buffer's nearest depth: 0.2 ms at 512², for the filters that fade alone)
        f = f.for_reach(_reach(job, frame, (w, h)))
    shared = {
        "u_ao": 0,
        "u_bent_in": 2,
        "u_radius": job.radius,
        "u_far": cam.far,
        "u_ndc_scale": cam.scale,
        "u_ndc_offset": cam.offset,
    }
    spans = screen_box.on_grid(frame.spans, (w, h))
    *first, last = f.stages()
    for stage in first:  # into guided texels; the next stage then runs as it does alone
        uniforms = {**shared, **filter_uniforms(stage, meth.rays(job.samples))}
        ao_tex, bent_tex = _run(_Passes(pl, job, stage, uniforms, frame, spans), ao_tex, bent_tex, False, True)
    uniforms = {**shared, **filter_uniforms(last, meth.rays(job.samples))}
    return _run(_Passes(pl, job, last, uniforms, frame, spans), ao_tex, bent_tex, blocks, guided)


def _run(
    run: _Passes, ao_tex: moderngl.Texture, bent_tex: moderngl.Texture | None, blocks: bool, guided: bool
) -> tuple[moderngl.Texture, moderngl.Texture | None]:
    """One filter's passes (:func:`denoise`), blocked, as stored pairs or a pixel a fragment."""
    pl, job, f, uniforms, frame, spans = run.parts
    cam = job.camera
    w, h = ao_tex.size
    if blocks and not guided and blocked(f, bent_tex is not None):
        return _denoise_blocked(run, ao_tex), None
    if bent_tex is None and pl.image_stores and contiguous(f):
        return _denoise_stored_pairs(run, ao_tex, guided), None
    src, bsrc = ao_tex, bent_tex
    passes = f.passes()
    for k, (direction, step, _) in enumerate(passes):
        last = k == len(passes) - 1 and not guided  # (``guided``: the last one keeps the guided texel too)
        prog = blur_program(pl, f, cam.orthographic, job.normal_encoding, bent_tex is not None, not last)
        write_kernel(prog, f)
        pass_uniforms = {"u_direction": direction, "u_step": step, **along_uniforms(f, step)}
        set_uniforms(prog, {**uniforms, **pass_uniforms})
        comps, dtype, background = _pass_target(job, ao_tex, last)
        dst = frame.texture((w, h), comps, dtype)
        bdst = None if bsrc is None else frame.texture((w, h), 4, "f2")
        screen_box.fill(frame, spans, (dst, background), (bdst, BENT_BACKGROUND))
        fbo = frame.own(pl.ctx.framebuffer([dst] if bdst is None else [dst, bdst]))
        fbo.use()
        src.use(0)
        if bsrc is not None:
            bsrc.use(2)
        screen_box.draw(pl.ctx, pl._quad_vaos[id(prog)], spans)
        src, bsrc = dst, bdst
    return src, bsrc


def along_uniforms(f: filters.Filter, step: int) -> dict[str, float]:
    """The shares of the along-ray distance a pass of ``f`` at ``step`` keeps (filters.Filter.along_shares)."""
    share, even = f.extent_along(step)
    return {"u_extent_along": share, "u_extent_along_even": even}


def filter_uniforms(f: filters.Filter, rays: int) -> dict[str, Any]:
    """What a pass of ``f`` reads of its filter beside the kernel, at ``rays`` a pixel."""
    return {
        "u_plane": f.plane,
        "u_depth_steps": f.depth_steps,
        "u_normal_floor": f.normal_floor,
        "u_extent": f.extent_for(rays),
        "u_slope_ridge": f.ridge_for(rays),
    }


def _reach(job: RenderJob, frame: Any, size: tuple[int, int]) -> float:
    """The most texels R spans on the AO's grid of ``size`` (denoise.py: reach_texels), from the G-buffer read
    back; infinite for any other than the packed one (the fade then decides everywhere)."""
    g = frame.gbuffer
    if g is None or g.dtype != np.uint8 or g.ndim != 3 or g.shape[2] != 4:
        return math.inf
    cam = job.camera
    return reach_texels(g, cam.far, cam.scale, job.radius, cam.orthographic, size)


def _pass_target(job: RenderJob, ao_tex: moderngl.Texture, last: bool) -> tuple[int, str, tuple[float, ...]]:
    """(components, dtype, what it holds on background) of a denoiser pass's target: AO alone after the last
    pass, else the guided texel."""
    return (1, "f4" if job.ao_float else "f1", AO_BACKGROUND) if last else (4, ao_tex.dtype, GUIDED_BACKGROUND)


@dataclasses.dataclass(frozen=True)
class _Passes:
    """What a denoiser's passes of one kind are drawn with: the pipeline, the job, its filter, the uniforms
    every pass shares, the frame and the spans of the AO's grid."""

    pl: Any
    job: RenderJob
    f: filters.Filter
    uniforms: dict[str, Any]
    frame: Any
    spans: screen_box.Spans | None

    @property
    def parts(self) -> tuple[Any, RenderJob, filters.Filter, dict[str, Any], Any, screen_box.Spans | None]:
        return self.pl, self.job, self.f, self.uniforms, self.frame, self.spans  # (astuple would deep-copy)


def _denoise_stored_pairs(run: _Passes, ao_tex: moderngl.Texture, guided: bool) -> moderngl.Texture:
    """blur.frag's stored pairs (BLOCKS 3): every pass two pixels a fragment, written with image stores into a
    texture of the usual layout; the same weights and sums as a pixel a fragment, bit for bit."""
    pl, job, f, uniforms, frame, spans = run.parts
    cam = job.camera
    w, h = ao_tex.size
    src = ao_tex
    passes = f.passes()
    for k, (direction, step, _) in enumerate(passes):
        last = k == len(passes) - 1 and not guided
        comps, dtype, background = _pass_target(job, ao_tex, last)
        fmt = IMAGE_FORMATS[dtype, comps]
        prog = blur_program(pl, f, cam.orthographic, job.normal_encoding, False, not last, STORED_PAIRS, out_format=fmt)
        write_kernel(prog, f)
        pass_uniforms = {"u_direction": direction, "u_step": step, "u_out": 1, **along_uniforms(f, step)}
        set_uniforms(prog, {**uniforms, **pass_uniforms})
        dst = frame.texture((w, h), comps, dtype)
        screen_box.fill(frame, spans, (dst, background))
        # The fragments: runs of `step` pairs, 2 x step pixels each, along the pass's axis.
        along = w if direction == (1, 0) else h
        runs = -(-along // (2 * step)) * step
        grid = frame.texture((runs, h) if direction == (1, 0) else (w, runs), 1, "f1")  # only sized, never written
        frame.own(pl.ctx.framebuffer([grid])).use()
        src.use(0)
        dst.bind_to_image(1, read=False, write=True)
        on_grid = None if spans is None else spans.pairs(step, direction == (1, 0), grid.size)
        screen_box.draw(pl.ctx, pl._quad_vaos[id(prog)], on_grid)
        pl.ctx.memory_barrier()  # the stores reach what the next pass, the upsample or the readback reads
        src = dst
    return src


def _denoise_blocked(run: _Passes, ao_tex: moderngl.Texture) -> moderngl.Texture:
    """blur.frag's blocked passes: the horizontal one two pixels a fragment into half-width targets of the
    even and odd columns, the vertical one a 2x2 block a fragment (3 texels a pixel each, not 5)."""
    pl, job, f, uniforms, frame, spans = run.parts
    cam = job.camera
    w, h = ao_tex.size
    half_w, half_h = (w + 1) // 2, (h + 1) // 2
    even = frame.texture((half_w, h), 4, ao_tex.dtype)
    odd = frame.texture((half_w, h), 4, ao_tex.dtype)
    out = frame.texture((half_w, half_h), 4, "f4" if job.ao_float else "f1")
    screen_box.fill(frame, spans, (even, GUIDED_BACKGROUND), (odd, GUIDED_BACKGROUND), (out, AO_BACKGROUND))
    for blocks, fbo, inputs in ((1, [even, odd], [ao_tex]), (2, [out], [even, odd])):
        prog = blur_program(pl, f, cam.orthographic, job.normal_encoding, False, False, blocks)
        write_kernel(prog, f)
        set_uniforms(prog, {**uniforms, "u_odd": 1, "u_size": (w, h), **along_uniforms(f, 1)})
        frame.own(pl.ctx.framebuffer(fbo)).use()
        for unit, tex in enumerate(inputs):
            tex.use(unit)
        on_grid = None if spans is None else spans.blocks(2, blocks, fbo[0].size)  # 2x1 texels, then 2x2
        screen_box.draw(pl.ctx, pl._quad_vaos[id(prog)], on_grid)
    return out


def write_kernel(prog: moderngl.Program, f: filters.Filter) -> None:
    """The filter's kernel weights (and, fading, its narrow kernel's and the fade's range) into a blur pass."""
    kernel, narrow = f.kernels()
    prog["u_kernel"].write(kernel.astype("f4").tobytes())
    if narrow is not None:
        prog["u_kernel_narrow"].write(narrow.astype("f4").tobytes())
        prog["u_fade_texels"].value = tuple(f.fade_texels)


def blur_defines(f: filters.Filter, orthographic: bool, encoding: str) -> str:
    offsets = [k for k in f.offsets if k != 0]
    return (
        f"#define TAP_COUNT {len(offsets)}\n#define TAP_OFFSETS int[{len(offsets)}]({', '.join(map(str, offsets))})\n"
        f"#define KERNEL_SIZE {len(f.kernel)}\n#define KERNEL_FADE {int(bool(f.narrow))}\n"
        f"#define NORMAL_SQUARINGS {int(f.normal_squarings)}\n"
        f"#define USE_EXTENT {1 if f.extent > 0 else 0}\n#define LOCAL_LINEAR {int(f.slope_ridge is not None)}\n"
        f"#define PHASE_BALANCE {int(f.phase_balance)}\n#define SYMMETRIC {int(f.symmetric)}\n"
        f"#define EVEN_ALONG {int(f.even_along)}\n" + variant_defines(orthographic, encoding)
    )


# The full-resolution targets a half-resolution AO pass reads, picked at every other texel.
HALF_TARGETS = ("face", "back", "back2", "raster")


def upsample_program(
    pl: Any, orthographic: bool, encoding: str, guided: bool, quads: bool, ao_float: bool = False, bent: bool = False
) -> moderngl.Program:
    """The upsample (shaders/upsample.frag); with ``quads``, its stored quads (GL 4.2 image stores) into
    8-bit or (``ao_float``) float AO; with ``bent``, the bent normals too."""
    defines = variant_defines(orthographic, encoding) + f"#define GUIDED_AO {int(guided)}\n#define BENT {int(bent)}\n"
    if quads:
        defines += f"#define STORED_QUADS 1\n#define OUT_FORMAT {IMAGE_FORMATS[('f4' if ao_float else 'f1', 1)]}\n"
        return pl._cached("fullscreen.vert", "upsample.frag", defines=defines, version="#version 420 core")
    return pl._cached("fullscreen.vert", "upsample.frag", defines=defines)


def upsample_programs(pl: Any) -> None:
    """Compile the common case's upsamples (perspective, camera-space normals; guided or not, 8-bit or float
    AO, with or without bent normals) at start-up: one that fails to compile fails there."""
    for guided, ao_float, bent in itertools.product((False, True), repeat=3):
        upsample_program(pl, False, "camera", guided, pl.image_stores, ao_float, bent)


def downsample(pl: Any, src: moderngl.Texture, size: tuple[int, int], frame: Any) -> moderngl.Texture:
    """Texel 2q of ``src`` at texel q of a new texture of ``size`` (shaders/downsample.frag): exact values."""
    integer = src.dtype.startswith("u") or src.dtype.startswith("i")
    dst = frame.texture(size, src.components, src.dtype)
    frame.own(pl.ctx.framebuffer([dst])).use()
    src.use(0)
    prog = pl._downsample_progs[integer]
    set_uniforms(prog, {"u_src": 0})
    pl._quad_vaos[id(prog)].render(moderngl.TRIANGLE_STRIP)
    return dst


def half_resolution_ao(
    pl: Any,
    job: RenderJob,
    draw: GpuMesh,
    gtex: moderngl.Texture,
    extra: dict[str, moderngl.Texture],
    frame: Any,
) -> tuple[moderngl.Texture, moderngl.Texture | None]:
    """AO (and bent normals when asked for) and its denoiser at half resolution, on every other texel of the
    full-resolution G-buffer (and back layer, face normals, the traced surface), then up to full resolution
    guided by the G-buffer (shaders/upsample.frag). The mesh is rasterised once, at full resolution."""
    cam = job.camera
    half = dataclasses.replace(job, camera=upsample.half_camera(cam))
    if m.METHODS[job.method].back_layer:
        extra.update(back_layers(pl, job, draw, gtex, frame))
        frame.lap("back")
    size = (half.camera.width, half.camera.height)
    gtex_half = downsample(pl, gtex, size, frame)
    extra_half = {k: downsample(pl, t, size, frame) for k, t in extra.items() if k in HALF_TARGETS}
    frame.lap("downsample")
    keep = frame.gbuffer
    ao_half, bent_half = pl._ao_pass(half, gtex_half, frame, extra_half)
    frame.gbuffer = keep  # a CPU method read the half G-buffer back: the outputs need the full one
    frame.lap("ao")
    if job.blur:
        # The last pass keeps the guided texel: the upsample then reads AO and depth in one fetch a sample.
        ao_half, bent_half = pl._blur_pass(half, ao_half, bent_half, frame, guided=True)
        frame.lap("blur")
    out = frame.texture((cam.width, cam.height), 1, "f4" if job.ao_float else "f1")
    bent = None if bent_half is None else frame.texture((cam.width, cam.height), 4, "f2")
    spans = screen_box.on_grid(frame.spans, (cam.width, cam.height))
    screen_box.fill(frame, spans, (out, AO_BACKGROUND), (bent, BENT_BACKGROUND))
    # Stored quads where image stores are (GL 4.2): a fragment per half texel writes its four full pixels
    # (shaders/upsample.frag); else a pixel a fragment. The pass at 512² on llvmpipe (medians of 5 rounds in
    # turn): bunny 11.1 -> 10.0 ms, Cornell box 8.9 -> 7.3; at 256² 2.63 -> 2.47.
    quads = bool(pl.image_stores)
    if quads:
        frame.own(pl.ctx.framebuffer([frame.texture(size, 1, "f1")])).use()  # the grid: only sized, never written
        out.bind_to_image(2, read=False, write=True)
        if bent is not None:
            bent.bind_to_image(3, read=False, write=True)
    else:
        frame.own(pl.ctx.framebuffer([out] if bent is None else [out, bent])).use()
    ao_half.use(0)
    gtex.use(1)
    if bent_half is not None:
        bent_half.use(4)
    prog = upsample_program(pl, cam.orthographic, job.normal_encoding, job.blur, quads, job.ao_float, bent is not None)
    uniforms = {
        "u_ao": 0,
        "u_gbuffer": 1,
        "u_bent": 4,
        "u_ndc_scale": cam.scale,
        "u_ndc_offset": cam.offset,
        "u_far": cam.far,
        "u_plane_sigma": upsample.PLANE_SIGMA,
        "u_depth_steps": upsample.DEPTH_STEPS,
    }
    set_uniforms(prog, {**uniforms, "u_out": 2, "u_bent_out": 3} if quads else uniforms)
    # (stored quads: a fragment a half texel, its 2x2 pixels)
    on_grid = spans.blocks(2, 2, size) if quads and spans is not None else spans
    screen_box.draw(pl.ctx, pl._quad_vaos[id(prog)], on_grid)
    if quads:
        pl.ctx.memory_barrier()  # the stores reach the readback
    frame.lap("upsample")
    return out, bent
