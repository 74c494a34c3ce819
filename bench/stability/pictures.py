"""Picture strips for the report: method | reference | signed error, one row per method."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

# -- pictures -----------------------------------------------------------------------------------------


def error_rgb(ao: np.ndarray, ref: np.ndarray, surface: np.ndarray, scale: float = 0.5) -> np.ndarray:
    """Signed error as colour: red = too dark (over-occluded), blue = too open, white = right, grey =
    background. Full colour at |error| >= ``scale``."""
    e = np.clip((ao - ref) / scale, -1, 1)
    rgb = np.ones((*ao.shape, 3))
    pos, neg = np.clip(e, 0, 1), np.clip(-e, 0, 1)
    rgb[..., 0] -= pos  # too open: towards blue
    rgb[..., 1] -= pos + neg
    rgb[..., 2] -= neg  # too dark: towards red
    rgb = np.clip(rgb, 0, 1)
    rgb[~surface] = 0.75
    return (rgb * 255 + 0.5).astype(np.uint8)


ERROR_STEPS = 48  # a palette step is 1/48 of full colour: 0.005 of error at the samples' 0.25
LABEL_RGB = (220, 0, 120)


def _palette() -> np.ndarray:
    """The error pictures' one palette: both error ramps, the label's colour and greys in what is left.

    A median cut over the whole picture lumped the few fully red pixels with the background grey
    (the hemisphere's cornell-box drew a grey blotch on its right wall where it is 0.2 too dark)."""
    fade = np.round(255 * (1 - np.arange(1, ERROR_STEPS + 1) / ERROR_STEPS))
    blue = [(f, f, 255) for f in fade]
    red = [(255, f, f) for f in fade]
    n_grey = 256 - len(blue) - len(red) - 1
    greys = [(g, g, g) for g in np.round(np.linspace(0, 255, n_grey))]
    return np.array([*greys, *blue, *red, LABEL_RGB], dtype=np.int64)


def save_indexed(picture: Image.Image, path: Path) -> None:
    """Save an RGB error picture as a 256-colour PNG (half the bytes of a median cut's) by the nearest
    colour in a fixed palette, so no hue is merged into another whatever the picture holds. Pillow's own
    mapping to a given palette is off by up to 4 levels; this one is exact."""
    rgb = np.asarray(picture.convert("RGB")).astype(np.int64)
    keys, inverse = np.unique((rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2], return_inverse=True)
    colours = np.stack([keys >> 16, (keys >> 8) & 255, keys & 255], axis=-1)
    pal = _palette()
    nearest = np.argmin(((colours[:, None, :] - pal[None, :, :]) ** 2).sum(-1), axis=1)
    index = nearest[inverse].reshape(rgb.shape[:2]).astype(np.uint8)
    out = Image.frombytes("P", (index.shape[1], index.shape[0]), index.tobytes())
    out.putpalette(pal.astype(np.uint8).ravel().tolist())
    path.parent.mkdir(parents=True, exist_ok=True)
    out.save(path, optimize=True)


def _gray(a: np.ndarray) -> np.ndarray:
    g = (np.clip(a, 0, 1) * 255 + 0.5).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=-1)


def strip(path: Path, rows: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]], panel: int = 160) -> None:
    """A PNG with one row per entry: the method's AO | the reference | the error map, each ``panel`` px
    wide (nearest-neighbour scaling keeps one-pixel artefacts visible), the label over the first panel."""
    tiles = []
    for label, ao, ref, surface in rows:
        h, w = ao.shape
        scale = panel / max(h, w)
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        cells = [_gray(ao), _gray(ref), error_rgb(ao, ref, surface)]
        ims = [Image.fromarray(c).resize(size, Image.NEAREST) for c in cells]
        row = Image.new("RGB", (3 * size[0] + 8, size[1] + 4), (255, 255, 255))
        for i, im in enumerate(ims):
            row.paste(im, (i * (size[0] + 4), 2))
        ImageDraw.Draw(row).text((4, 4), label, fill=LABEL_RGB)
        tiles.append(row)
    width = max(t.width for t in tiles)
    out = Image.new("RGB", (width, sum(t.height for t in tiles)), (255, 255, 255))
    y = 0
    for t in tiles:
        out.paste(t, (0, y))
        y += t.height
    save_indexed(out, path)
