"""Where a frame's surface lies on screen, so that the full-screen passes after the G-buffer shade no more.

llvmpipe runs a fragment shader's branches both ways across a pixel block, so a pass that returns early on
background still pays for it: the 512² bunny's blur took 6-10 ms whether the bunny covered 53% of the frame
or 1%, and the upsample 5-7 ms (the same view from four distances; the hemisphere's AO pass, whose sample
loop does end early, fell with the cover). The AO pass, the denoiser's passes and the upsample draw only
within :class:`Spans`: for each band of ``BAND`` rows, the columns from its first surface pixel to its last
(from the G-buffer, read back once a frame anyway), each band one scissored draw. What lies outside is
background in the G-buffer, where every one of those passes writes a constant (AO 1, the guided texel's
background, no bent normal): the targets are cleared to it first, so the images are the same bit for bit
(tests/gl/test_screen_box.py). The downsample and the rasterising passes are left whole: the first is a
copy (about 1 ms for its targets at 512²), the others cover their triangles only. bench/screen_box.py
measures what the spans save.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import moderngl
import numpy as np

from service.render import packing

BAND = 32  # rows a span: 0.59 of the 512² bunny (cover 0.53) in 15 draws; 16 rows 0.56 in 29, 64 rows 0.64 in 8
# Below this many pixels a side a frame draws whole: nothing to gain, and the downsample's clamp makes a
# half texel stand for another pixel than 2q in images 1 pixel wide.
MIN_SIDE = 64
Rect = tuple[int, int, int, int]  # x0, y0, x1, y1: half-open, in GL window coordinates (row 0 at the bottom)
Axis = Callable[[int, int], tuple[int, int]]  # a pass grid's fragments [lo', hi') for the pixels [lo, hi)

# What the passes write where the G-buffer is background, as clear colours (shaders/packing.glsl:
# guided_ao, blur.frag, upsample.frag): the guided texel (AO 1, depth/far 1, the G-buffer's clear normal
# bytes), AO alone, a block of four AO values, bent normals.
GUIDED_BACKGROUND = (1.0, 1.0, 128 / 255, 128 / 255)
AO_BACKGROUND = (1.0, 1.0, 1.0, 1.0)
BENT_BACKGROUND = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Spans:
    """Rectangles on a pass's grid of ``size`` (width, height) that hold every fragment the pass must shade."""

    rects: tuple[Rect, ...]
    size: tuple[int, int]

    @property
    def whole(self) -> bool:
        """One rectangle over the whole grid: draw as before, clear nothing."""
        return self.rects == ((0, 0, *self.size),)

    def blocks(self, bx: int, by: int, size: tuple[int, int]) -> Spans:
        """On a grid whose fragment (i, j) stands for the pixels (bx i .. bx i + bx - 1, by j .. by j + by - 1):
        the blocked passes (2x1, 2x2), the upsample's stored quads (2x2) and the half-resolution texels (2x2:
        texel q is pixel 2q)."""
        return self._mapped(lambda lo, hi: (lo // bx, -(-hi // bx)), lambda lo, hi: (lo // by, -(-hi // by)), size)

    def pairs(self, step: int, along_x: bool, size: tuple[int, int]) -> Spans:
        """On the stored pairs' grid (shaders/blur.frag, BLOCKS 3): fragment a of the pass's axis computes
        pixels x0 and x0 + s, x0 = (a / s) 2s + a % s, so the pixels [x0, x1) are fragments
        [s (x0 / 2s), s ceil(x1 / 2s))."""

        def axis(lo: int, hi: int) -> tuple[int, int]:
            return step * (lo // (2 * step)), step * -(-hi // (2 * step))

        return self._mapped(axis, _same, size) if along_x else self._mapped(_same, axis, size)

    def _mapped(self, fx: Axis, fy: Axis, size: tuple[int, int]) -> Spans:
        out: list[Rect] = []
        w, h = size
        for x0, y0, x1, y1 in self.rects:
            (a0, a1), (b0, b1) = fx(x0, x1), fy(y0, y1)
            rect = (max(a0, 0), max(b0, 0), min(a1, w), min(b1, h))
            if rect[0] < rect[2] and rect[1] < rect[3]:
                out.append(rect)
        return Spans(_merged(out), size)


def _same(lo: int, hi: int) -> tuple[int, int]:
    return lo, hi


def on_grid(spans: Spans | None, size: tuple[int, int]) -> Spans | None:
    """The frame's spans on a pass's target of ``size``: the full image's, or its half-resolution texels'
    (service/render/upsample.py: half_size); None (draw it all) for any other grid."""
    if spans is None or size == spans.size:
        return spans
    w, h = spans.size
    if size == ((w + 1) // 2, (h + 1) // 2):
        return spans.blocks(2, 2, size)
    return None


def _merged(rects: list[Rect]) -> tuple[Rect, ...]:
    """Vertically adjacent rectangles of the same columns as one (fewer draws), in order."""
    out: list[Rect] = []
    for r in sorted(set(rects), key=lambda r: (r[1], r[0])):
        if out and out[-1][0] == r[0] and out[-1][2] == r[2] and out[-1][3] >= r[1]:
            last = out.pop()
            r = (r[0], last[1], r[2], max(last[3], r[3]))
        out.append(r)
    return tuple(out)


def of_gbuffer(gbuffer: np.ndarray) -> Spans | None:
    """The spans of a packed G-buffer's surface ((H, W, 4) uint8, row 0 at the top): a band of BAND rows
    from the bottom (GL's row 0) each, the columns from its first surface pixel to its last; none where
    nothing was drawn. None for a frame under MIN_SIDE a side."""
    h, w = gbuffer.shape[:2]
    if min(h, w) < MIN_SIDE:
        return None
    # One word a texel, its two depth bytes the top 16 bits (both 255 on background alone): a column of a
    # band holds surface where its least word is below 0xFFFF0000 (0.1 ms at 512²; a mask and any(), 0.7).
    words = np.ascontiguousarray(gbuffer).view("<u4").reshape(h, w)
    full = h // BAND
    top = h - full * BAND  # rows of the top band, short of BAND (row 0 of the array is the image's top)
    least = np.empty((full + (top > 0), w), dtype=np.uint32)
    least[:full] = words[top:].reshape(full, BAND, w).min(axis=1)[::-1]  # GL band 0 is the bottom one
    if top:
        least[full] = words[:top].min(axis=0)
    cols = least < np.uint32(packing.BACKGROUND_CODE << 16)
    rects: list[Rect] = []
    for b in np.flatnonzero(cols.any(axis=1)):
        xs = np.flatnonzero(cols[b])
        rects.append((int(xs[0]), int(b * BAND), int(xs[-1]) + 1, int(min((b + 1) * BAND, h))))
    return Spans(_merged(rects), (w, h))


def draw(ctx: moderngl.Context, vao: moderngl.VertexArray, spans: Spans | None) -> None:
    """The full-screen quad, into the framebuffer in use, scissored to each span (all of it without spans)."""
    if spans is None or spans.whole:
        vao.render(moderngl.TRIANGLE_STRIP)
        return
    for x0, y0, x1, y1 in spans.rects:
        ctx.scissor = (x0, y0, x1 - x0, y1 - y0)
        vao.render(moderngl.TRIANGLE_STRIP)
    ctx.scissor = None


def fill(frame: Any, spans: Spans | None, *targets: tuple[moderngl.Texture | None, tuple[float, ...]]) -> None:
    """Targets a pass will draw only within ``spans``: each (texture or None, colour) cleared to what the pass
    writes on background."""
    if spans is not None and not spans.whole:
        for texture, colour in targets:
            if texture is not None:
                frame.own(frame.ctx.framebuffer([texture])).clear(*colour)
