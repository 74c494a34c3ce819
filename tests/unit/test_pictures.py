"""The error pictures in docs/ keep their colours when saved with 256 of them.

A median cut over a whole samples picture once merged its few fully red pixels with the background grey, so
the hemisphere's worst too-dark patch on the cornell-box read as background."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from bench.stability.pictures import ERROR_STEPS, LABEL_RGB, error_rgb, save_indexed


def test_every_error_and_grey_keeps_its_meaning(tmp_path: Path) -> None:
    # a picture as bench.samples draws one: greys mostly, a little full red, blue ramps, background, label
    ref = np.full((64, 256), 0.5)
    ao = ref + np.linspace(-0.3, 0.3, 256)[None, :]
    surface = np.ones_like(ref, dtype=bool)
    surface[:, :8] = False
    err = error_rgb(ao, ref, surface, scale=0.25)
    grey = np.repeat(np.repeat((np.linspace(0, 1, 256)[None, :] * 255 + 0.5).astype(np.uint8), 64, 0)[..., None], 3, -1)
    rgb = np.concatenate([np.tile(grey, (6, 1, 1)), err], axis=0)
    im = Image.fromarray(rgb)
    ImageDraw.Draw(im).text((10, 2), "hemisphere: 18.7 dB", fill=LABEL_RGB)
    path = tmp_path / "p.png"
    save_indexed(im, path)

    back = Image.open(path)
    assert back.mode == "P"
    out = np.asarray(back.convert("RGB")).astype(int)
    want = np.asarray(im).astype(int)
    # greys stay grey and within one palette step (159 greys: 0.8 of a level each side)
    g = out[64:384]
    assert (g[..., 0] == g[..., 1]).all() and (g[..., 1] == g[..., 2]).all()
    assert np.abs(g - want[64:384]).max() <= 1
    # the error panel: background grey stays grey, every error keeps its hue and is within half a ramp step
    e, we = out[384:], want[384:]
    assert (e[:, :8] == e[:, :8, :1]).all()
    red, blue = (ao - ref)[:, 8:] < -0.01, (ao - ref)[:, 8:] > 0.01
    assert (e[:, 8:][red][:, 0] == 255).all() and (e[:, 8:][red][:, 2] < 250).all()
    assert (e[:, 8:][blue][:, 2] == 255).all() and (e[:, 8:][blue][:, 0] < 250).all()
    assert np.abs(e[:, 8:] - we[:, 8:]).max() <= np.ceil(255 / ERROR_STEPS / 2)
    # full colour (beyond 0.25 either way) is exactly red or blue: the patch the median cut lost
    assert (e[:, 8] == [255, 0, 0]).all() and (e[:, -1] == [0, 0, 255]).all()
    # the label keeps its colour
    assert (out[:16] == LABEL_RGB).all(axis=-1).any()
