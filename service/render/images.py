"""Raw readback -> output file bytes. Each output has the formats that make sense for it (:data:`FORMATS`,
the first is its default): PNG as served since the start (8-bit AO, RGBA normal, 16-bit depth), 16-bit AO
carrying the float estimate, and float arrays as NPY (``numpy.save`` bytes) or EXR (the ``OpenEXR``
bindings). Normal and depth are decoded from the packed G-buffer the AO pass read (float depth from the
same draw's float target), so a client gets exactly the data the AO saw.

Float outputs (NPY and EXR):
- ``ao``: (H, W) float32 in [0, 1], 1 = open (and on the background). EXR channel ``Y``.
- ``normal``, ``bent_normal``: (H, W, 3) float32 camera-space unit vectors, zeros off the surface. EXR
  channels R, G, B (the vector) and A (1 on the surface), which the bindings read back as one "RGBA".
- ``depth``: (H, W) float32 view depth (along the view axis) in world units, 0 off the surface. EXR ``Z``.
- ``position``: (H, W, 3) float32 world-space position, NaN off the surface. EXR R, G, B, A as above.

The PNG writer is this module's own (the format is three chunks): every row gets the "Up" filter (the
difference to the row above, one NumPy subtraction for the whole image) and the rows are deflated by ISA-L
(``isal``) at levels 1-3, zlib's own levels 0 (stored) and 4-9. Measured at 512² (bench/limits.py): the
three outputs of a bunny view in 2.3 ms against Pillow's 20 ms at its level 1 (which tries every filter on
every row), and 6% smaller; zlib-ng's and libdeflate's fastest levels were 2-3x slower than ISA-L's, and
OpenCV and imagecodecs (libpng) no faster than Pillow. The output is a baseline, non-interlaced PNG that
any decoder reads (tests decode it with Pillow and with zlib and NumPy alone). Two renders of one view give
the same pixels, not always the same bytes: ISA-L once deflated the same rows of a 16x12 depth image to a
stream one byte shorter (CI, not reproduced in 3000 runs here), so compare decoded images, never PNG bytes.
"""

from __future__ import annotations

import io
import struct
import zlib
from functools import cache

import numpy as np
from PIL import Image

from service.render import packing
from service.render.job import RenderResult

try:  # ISA-L's deflate: a wheel for every platform the service runs on; zlib if it is missing
    from isal import isal_zlib as _isal
except ImportError:  # pragma: no cover - exercised by a test through _deflate's fallback
    _isal = None

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_FILTER_UP = 2
# PNG colour type and bit depth of each array kind: (ndim, channels, dtype) -> (colour type, bit depth)
_COLOUR = {(2, 1, "uint8"): (0, 8), (3, 3, "uint8"): (2, 8), (3, 4, "uint8"): (6, 8), (2, 1, "uint16"): (0, 16)}


def _chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(tag)))


def _deflate(data: bytes | memoryview, level: int) -> bytes:
    """A zlib stream of ``data``: level 0 stored, 1-3 ISA-L's levels 1-3, 4-9 zlib's."""
    if 1 <= level <= 3 and _isal is not None:
        return _isal.compress(data, level)
    return zlib.compress(data, level)


# Per output, the formats it can have; the first is the default. No png16 normals (the G-buffer holds 8 bits
# a component: 16 would widen, not add, precision), no 8-bit depth, and positions only as floats.
FORMATS: dict[str, tuple[str, ...]] = {
    "ao": ("png8", "png16", "npy", "exr"),
    "normal": ("png8", "npy", "exr"),
    "depth": ("png16", "npy", "exr"),
    "bent_normal": ("png8", "npy", "exr"),
    "position": ("npy", "exr"),
}
EXTENSIONS = {"png8": "png", "png16": "png", "npy": "npy", "exr": "exr"}
MEDIA_TYPES = {"png": "image/png", "npy": "application/octet-stream", "exr": "image/x-exr"}


def default_format(output: str) -> str:
    return FORMATS[output][0]


def formats_for(outputs: tuple[str, ...] | list[str], formats: dict[str, str] | None) -> dict[str, str]:
    """The format of every output asked for: the one named in ``formats``, else the output's default."""
    formats = formats or {}
    return {o: formats.get(o, default_format(o)) for o in outputs}


def png(array: np.ndarray, compress_level: int = 1) -> bytes:
    """PNG bytes of an (H,W) uint8 or uint16 grayscale, or (H,W,3|4) uint8 RGB(A) image, row 0 at the top."""
    a = np.ascontiguousarray(array)
    channels = a.shape[2] if a.ndim == 3 else 1
    kind = _COLOUR.get((a.ndim, channels, a.dtype.name))
    if kind is None or a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"png: unsupported image {a.shape} {a.dtype}")
    h, w = a.shape[:2]
    raw = (a.astype(">u2") if a.dtype == np.uint16 else a).view(np.uint8).reshape(h, -1)
    rows = np.empty((h, raw.shape[1] + 1), dtype=np.uint8)
    rows[:, 0] = _FILTER_UP
    rows[0, 1:] = raw[0]  # Up against the implicit all-zero row above the image
    np.subtract(raw[1:], raw[:-1], out=rows[1:, 1:])  # modulo 256, as the filter defines it
    ihdr = struct.pack(">IIBBBBB", w, h, kind[1], kind[0], 0, 0, 0)
    idat = _deflate(memoryview(rows).cast("B"), compress_level)
    return _SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")


@cache
def _normal_rgba_table() -> np.ndarray:
    """(65536,) little-endian RGBA words of packing.normal_image for each (R, G) byte pair of a surface
    texel (index R | G << 8): the served normal image by one lookup a pixel, bit for bit the twin's
    (the whole-image float64 decode cost ~10 ms at 512²)."""
    rg = np.arange(1 << 16)
    texels = np.stack([rg & 0xFF, rg >> 8, np.zeros_like(rg), np.zeros_like(rg)], axis=1).astype(np.uint8)
    return np.ascontiguousarray(packing.normal_image(texels)).view("<u4").reshape(-1)


def normal_image(gbuffer: np.ndarray) -> np.ndarray:
    """packing.normal_image of a camera-encoded G-buffer, by table."""
    h, w = gbuffer.shape[:2]
    word = np.ascontiguousarray(gbuffer).view("<u4").reshape(h, w)
    out = _normal_rgba_table()[word & 0xFFFF]
    out[(word >> 16) == 0xFFFF] = 0  # background: the clear texel's depth bytes (B, A) = (255, 255)
    return out.view(np.uint8).reshape(h, w, 4)


def npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def exr(channels: dict[str, np.ndarray]) -> bytes:
    """A scanline EXR (ZIP compression): float32 (H, W) arrays by channel name, or (H, W, 4) as "RGBA"."""
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    data = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in channels.items()}
    buf = io.BytesIO()
    OpenEXR.File(header, data).write(buf)
    return buf.getvalue()


def _normals(result: RenderResult) -> np.ndarray:
    return packing.unpack_normal_encoded(
        result.gbuffer, "view" if result.to_eye is not None else "camera", result.to_eye
    )


def bent_normals(result: RenderResult) -> np.ndarray:
    """(H, W, 3) float32 unit camera-space bent normals, zeros off the surface. Where the estimate has (almost)
    no length (nearly every direction occluded, so none is meaningful) the surface normal stands in."""
    assert result.bent is not None
    mask = packing.unpack_mask(result.gbuffer)
    b = np.asarray(result.bent, dtype=np.float32)
    length = np.sqrt(np.einsum("...k,...k->...", b, b))
    unit = b / np.maximum(length, np.float32(1e-30))[..., None]
    unit[~mask] = 0.0
    # Below 1e-3 (of the open length 2/3) the direction is noise (AO ~0, or fp16 rounding of a sum).
    fallback = mask & (length <= 1e-3)
    if fallback.any():
        to_eye = None if result.to_eye is None else result.to_eye[fallback]
        enc = "camera" if to_eye is None else "view"
        unit[fallback] = packing.unpack_normal_encoded(result.gbuffer[fallback], enc, to_eye)
    return unit


def _ao_float(result: RenderResult) -> np.ndarray:
    assert result.ao is not None
    if result.ao.dtype == np.uint8:
        return result.ao.astype(np.float32) / 255.0
    return np.clip(result.ao, 0.0, 1.0).astype(np.float32)


def _vectors(v: np.ndarray, mask: np.ndarray, fmt: str, compress_level: int) -> bytes:
    if fmt == "png8":
        return png(packing._served_normals(v, mask), compress_level)
    if fmt == "npy":
        return npy(v.astype(np.float32))
    return exr({"RGBA": np.dstack([v, mask.astype(np.float32)])})


def encode_output(result: RenderResult, name: str, fmt: str, compress_level: int = 1) -> bytes:
    """One output's file bytes in one format (checked against :data:`FORMATS` by the request layer)."""
    if fmt not in FORMATS.get(name, ()):
        raise ValueError(f"{name} cannot be encoded as {fmt}: it can be {', '.join(FORMATS.get(name, ()))}")
    if name == "ao":
        assert result.ao is not None
        if fmt == "png8":
            code = result.ao if result.ao.dtype == np.uint8 else np.floor(_ao_float(result) * 255 + 0.5)
            return png(code.astype(np.uint8), compress_level)
        ao = _ao_float(result)
        if fmt == "png16":  # the estimate at full precision: ao16 / 65535, not the 8-bit value widened
            return png(np.floor(ao.astype(np.float64) * 65535 + 0.5).astype(np.uint16), compress_level)
        return npy(ao) if fmt == "npy" else exr({"Y": ao})
    if name == "normal":
        if fmt == "png8":
            img = (
                normal_image(result.gbuffer)
                if result.to_eye is None
                else packing.normal_image_view(result.gbuffer, result.to_eye)
            )
            return png(img, compress_level)
        mask = packing.unpack_mask(result.gbuffer)
        return _vectors(np.where(mask[..., None], _normals(result), 0.0), mask, fmt, compress_level)
    if name == "bent_normal":
        return _vectors(bent_normals(result), packing.unpack_mask(result.gbuffer), fmt, compress_level)
    if name == "depth":
        if fmt == "png16":
            return png(packing.depth_image(result.gbuffer).astype(np.uint16), compress_level)
        assert result.depth is not None, "float depth needs the job's float_depth target"
        return npy(result.depth.astype(np.float32)) if fmt == "npy" else exr({"Z": result.depth})
    if name == "position":
        assert result.position is not None, "positions need the job's float_depth target"
        p = result.position
        if fmt == "npy":
            return npy(p)
        return exr({"RGBA": np.dstack([p, np.isfinite(p[..., :1]).astype(np.float32)])})
    raise ValueError(f"unknown output {name!r}")


def output_arrays(result: RenderResult, outputs: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The served PNG arrays of ao, normal and depth (their default formats), for tests and benchmarks."""
    arrays: dict[str, np.ndarray] = {}
    if "ao" in outputs:
        assert result.ao is not None
        arrays["ao"] = result.ao
    if "normal" in outputs:
        arrays["normal"] = (
            normal_image(result.gbuffer)
            if result.to_eye is None
            else packing.normal_image_view(result.gbuffer, result.to_eye)
        )
    if "depth" in outputs:
        arrays["depth"] = packing.depth_image(result.gbuffer).astype(np.uint16)
    return arrays


def encode_outputs(
    result: RenderResult, outputs: tuple[str, ...], compress_level: int = 1, formats: dict[str, str] | None = None
) -> dict[str, bytes]:
    return {
        name: encode_output(result, name, fmt, compress_level) for name, fmt in formats_for(outputs, formats).items()
    }


def decode_png(data: bytes) -> np.ndarray:
    """PNG bytes -> array (uint8 L/RGBA, uint16 for 16-bit grayscale); used by clients and tests."""
    with Image.open(io.BytesIO(data)) as im:
        arr = np.array(im)
    if arr.dtype == np.int32:  # Pillow may open 16-bit grayscale as mode I
        arr = arr.astype(np.uint16)
    return arr


def decode_exr(data: bytes) -> dict[str, np.ndarray]:
    """EXR bytes -> {channel: float32 array}: (H, W) per channel, R, G, B, A together as "RGBA" (H, W, 4)."""
    import OpenEXR

    with OpenEXR.File(io.BytesIO(data)) as f:
        return {name: np.array(ch.pixels) for name, ch in f.channels().items()}


def decode(data: bytes, fmt: str) -> np.ndarray | dict[str, np.ndarray]:
    """An output's bytes in its format (``meta["formats"]``) -> array (EXR: a dict of channels)."""
    if fmt in ("png8", "png16"):
        return decode_png(data)
    if fmt == "npy":
        return np.load(io.BytesIO(data), allow_pickle=False)
    if fmt == "exr":
        return decode_exr(data)
    raise ValueError(f"unknown format {fmt!r}")
