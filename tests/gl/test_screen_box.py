"""The passes after the G-buffer shade only the surface's spans (service/render/screen_box.py): the spans hold
every fragment that computes a surface pixel on each pass's grid, and the images are the same bit for bit as
when every pass covers the whole target."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import numpy as np
import pytest

from service.render import packing, screen_box
from service.render.job import MeshData, RenderJob
from service.render.methods import METHODS
from service.render.pipeline import Pipeline
from service.scene import views
from service.scene.mesh import load_mesh
from tests.conftest import project_mesh, torus_obj


def _gbuffer(mask: np.ndarray) -> np.ndarray:
    """A packed G-buffer (row 0 at the top) with surface where ``mask``."""
    g = np.tile(packing.BACKGROUND_TEXEL, (*mask.shape, 1))
    g[mask] = (120, 140, 10, 20)
    return g


def _blobs(h: int, w: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    mask = np.zeros((h, w), dtype=bool)
    for _ in range(3):
        cy, cx, r = rng.uniform(0, h), rng.uniform(0, w), rng.uniform(3, 30)
        mask |= (y - cy) ** 2 + (x - cx) ** 2 < r * r
    return mask


def _inside(spans: screen_box.Spans, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    hit = np.zeros(x.shape, dtype=bool)
    for x0, y0, x1, y1 in spans.rects:
        hit |= (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
    return hit


@pytest.mark.parametrize("seed", range(6))
def test_spans_hold_every_surface_pixel_band_by_band(seed: int) -> None:
    h, w = 131, 97
    mask = _blobs(h, w, seed)
    spans = screen_box.of_gbuffer(_gbuffer(mask))
    assert spans is not None and spans.size == (w, h)
    gl = mask[::-1]  # GL rows
    ys, xs = np.nonzero(gl)
    assert _inside(spans, xs, ys).all()
    # tight: each band's span runs from its first surface column to its last
    for b in range(-(-h // screen_box.BAND)):
        band = gl[b * screen_box.BAND : (b + 1) * screen_box.BAND]
        cols = np.flatnonzero(band.any(axis=0))
        row = b * screen_box.BAND
        covering = [r for r in spans.rects if r[1] <= row < r[3]]
        if len(cols) == 0:
            assert not covering
        else:
            assert [(r[0], r[2]) for r in covering] == [(cols[0], cols[-1] + 1)]
    assert not spans.whole


def test_no_surface_no_spans_and_small_frames_draw_whole() -> None:
    empty = screen_box.of_gbuffer(_gbuffer(np.zeros((80, 70), dtype=bool)))
    assert empty is not None and empty.rects == ()
    full = screen_box.of_gbuffer(_gbuffer(np.ones((80, 70), dtype=bool)))
    assert full is not None and full.whole
    assert screen_box.of_gbuffer(_gbuffer(np.ones((63, 200), dtype=bool))) is None


def _fragments_needed(gl_mask: np.ndarray, pixels_of) -> set[tuple[int, int]]:  # type: ignore[no-untyped-def]
    h, w = gl_mask.shape
    return {(fx, fy) for fx, fy, px, py in pixels_of if 0 <= px < w and 0 <= py < h and gl_mask[py, px]}


@pytest.mark.parametrize("seed", range(4))
def test_each_pass_grid_keeps_every_fragment_that_computes_a_surface_pixel(seed: int) -> None:
    h, w = 131, 97
    mask = _blobs(h, w, 10 + seed)
    gl = mask[::-1]
    spans = screen_box.of_gbuffer(_gbuffer(mask))
    assert spans is not None
    grids = {
        # blocked horizontal pass (2x1), vertical (2x2), the upsample's quads (2x2)
        "blocks 2x1": (spans.blocks(2, 1, ((w + 1) // 2, h)), lambda fx, fy: [(2 * fx + k, fy) for k in (0, 1)]),
        "blocks 2x2": (
            spans.blocks(2, 2, ((w + 1) // 2, (h + 1) // 2)),
            lambda fx, fy: [(2 * fx + i, 2 * fy + j) for i in (0, 1) for j in (0, 1)],
        ),
    }
    for step in (1, 2, 4):
        runs_x, runs_y = -(-w // (2 * step)) * step, -(-h // (2 * step)) * step

        def along(a: int, s: int = step) -> list[int]:
            x0 = (a // s) * 2 * s + a % s
            return [x0, x0 + s]

        grids[f"pairs x {step}"] = (
            spans.pairs(step, True, (runs_x, h)),
            lambda fx, fy, along=along: [(x, fy) for x in along(fx)],
        )
        grids[f"pairs y {step}"] = (
            spans.pairs(step, False, (w, runs_y)),
            lambda fx, fy, along=along: [(fx, y) for y in along(fy)],
        )
    for name, (on_grid, pixels) in grids.items():
        gw, gh = on_grid.size
        need = _fragments_needed(
            gl, [(fx, fy, px, py) for fx in range(gw) for fy in range(gh) for px, py in pixels(fx, fy)]
        )
        fx, fy = np.array(sorted(need)).T
        assert _inside(on_grid, fx, fy).all(), name
    # half-resolution texels: texel q is pixel 2q
    half = screen_box.on_grid(spans, ((w + 1) // 2, (h + 1) // 2))
    assert half is not None
    qy, qx = np.nonzero(gl[::2, ::2])
    assert _inside(half, qx, qy).all()
    assert screen_box.on_grid(spans, (w + 5, h)) is None  # a grid it does not know: drawn whole


@pytest.fixture(scope="module")
def scenes() -> Iterator[list[tuple[object, views.CameraSpec]]]:
    spot = load_mesh(project_mesh("spot.obj").read_bytes(), "spot.obj")
    torus = load_mesh(torus_obj(), "torus.obj")
    yield [
        (spot, views.CameraSpec.look_at((1.6, 0.9, 2.2), (0.0, 0.1, 0.0), fov_y_deg=40)),
        (torus, views.CameraSpec.look_at((0.5, 2.5, 3.0), (0.0, 0.0, 0.0), fov_y_deg=50)),
        (torus, views.CameraSpec.look_at((0.5, 2.5, 3.0), (0.0, 0.0, 0.0), projection="orthographic", ortho_height=4)),
    ]


@pytest.mark.parametrize("method", ["hemisphere", "hbao", "gtao", "ssrt", "rtao"])
def test_images_are_the_same_bit_for_bit_with_the_passes_scissored(pipeline, scenes, method: str) -> None:
    """Every AO route (full and half resolution, blocked, stored pairs and plain passes, 8-bit and float AO,
    bent normals, both projections, blur on and off) with the spans against every pass drawn whole."""
    checked = 0
    for (geometry, spec), half, ao_format, bent, blur in itertools.product(
        scenes, (1.0, 0.5), ("png8", "npy"), (False, True), (True, False)
    ):
        if not blur and (half < 1 or bent):
            continue
        cam = views.build(spec, geometry, 131, 97)
        job = RenderJob(
            mesh_id=geometry.mesh_id,
            camera=cam,
            method=method,
            samples=METHODS[method].default_samples,
            radius=0.25,
            blur=blur,
            outputs=("ao", "normal", "depth") + (("bent_normal",) if bent else ()),
            formats={"ao": ao_format},
            mesh=MeshData.of(geometry),
            ao_scale=half,
        )
        results = []
        for on in (False, True):
            Pipeline.screen_boxes = on
            try:
                results.append(pipeline.render(job))
            finally:
                Pipeline.screen_boxes = True
        whole, scissored = results
        spans = screen_box.of_gbuffer(scissored.gbuffer)
        assert spans is not None and not spans.whole  # the scissored route was taken
        assert np.array_equal(whole.gbuffer, scissored.gbuffer)
        assert whole.ao is not None and scissored.ao is not None
        assert whole.ao.dtype == scissored.ao.dtype and np.array_equal(whole.ao, scissored.ao), (spec, half, ao_format)
        if bent:
            assert whole.bent is not None and scissored.bent is not None
            assert np.array_equal(whole.bent, scissored.bent, equal_nan=True)
        checked += 1
    assert checked == 3 * (2 * 2 * 2 + 2)
