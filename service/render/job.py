"""What crosses the process boundary: plain data only (arrays, numbers, strings), never GL handles."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from service.scene.camera import Camera
from service.scene.geometry import Geometry
from service.scene.solid import NOT_SOLID, Solid

# Every image a render can return, in the order they are listed everywhere (API, CLI, docs); a request that
# names none gets the first three. bent_normal: the mean unoccluded direction; position: world space (float
# formats only; service.render.images).
DEFAULT_OUTPUTS = ("ao", "normal", "depth")
OUTPUTS = (*DEFAULT_OUTPUTS, "bent_normal", "position")


@dataclass(frozen=True)
class MeshData:
    mesh_id: str
    vertices: np.ndarray  # (V,3) float32
    normals: np.ndarray  # (V,3) float32
    faces: np.ndarray  # (F,3) uint32
    # The last ``hidden_faces`` faces occlude but are not seen (a ground with "visible": false): drawn into
    # the G-buffer for the AO only, then cleared from every output; primary rays pass through them.
    hidden_faces: int = 0
    # Which leading faces close solids (scene/solid.py): the G-buffer culls their back faces when the camera
    # is outside them.
    solid: Solid = NOT_SOLID

    @classmethod
    def of(cls, g: Geometry, hidden_faces: int = 0) -> MeshData:
        """What a worker needs of a mesh: its arrays, picklable (``hidden_faces``: see the field)."""
        closed = g.solid if g.solid.faces <= g.triangles - hidden_faces else NOT_SOLID
        return cls(g.mesh_id, g.vertices, g.normals, g.faces, hidden_faces, closed)


@dataclass(frozen=True)
class RenderJob:
    mesh_id: str
    camera: Camera
    method: str
    samples: int
    radius: float
    blur: bool
    outputs: tuple[str, ...]
    params: dict[str, float] = field(default_factory=dict)  # method parameters (bias, falloff, ...)
    mesh: MeshData | None = None  # None when the worker already holds this mesh
    png_compress_level: int = 1
    seed: int = 0
    crop: tuple[int, int] = (0, 0)  # guard band (rows, columns) cut from each side before the outputs
    note: str | None = None  # what planning chose and why (method "auto"), reported in meta
    frame: dict[str, Any] | None = None  # which transforms.json frame the view is (index, file_path), for meta
    normal_encoding: str = "camera"  # how the G-buffer holds normals: "camera" or "view" (render/packing.py)
    formats: dict[str, str] = field(default_factory=dict)  # output -> png8 | png16 | npy | exr (images.py)
    ao_scale: float = 1.0  # 0.5: AO and blur at half resolution, then up (render/upsample.py)
    lod: bool = False  # rasterise a decimated level when the view's triangles are smaller than pixels (lod.py)

    @property
    def ao_float(self) -> bool:
        """AO kept as float32 through the AO pass, the blur and the readback (16-bit or float outputs)."""
        return "ao" in self.outputs and self.formats.get("ao", "png8") != "png8"

    @property
    def float_depth(self) -> bool:
        """The G-buffer pass also writes float32 view depth (float depth, world positions)."""
        return "position" in self.outputs or (
            "depth" in self.outputs and self.formats.get("depth", "png16") in ("npy", "exr")
        )

    @property
    def bent_normal(self) -> bool:
        return "bent_normal" in self.outputs

    @property
    def needs_ao(self) -> bool:
        """The AO pass runs for AO and for bent normals (they come from the same samples)."""
        return "ao" in self.outputs or self.bent_normal


@dataclass
class RenderResult:
    """Raw readback: the packed G-buffer the AO pass read, and the final AO (row 0 at the top)."""

    gbuffer: np.ndarray  # (H,W,4) uint8
    # (H,W) uint8, 255 = open (float32 in [0, 1] when the job's ao_float); None when AO was not asked for
    ao: np.ndarray | None
    timings_ms: dict[str, float]
    mesh_uploaded: bool = False  # False when the worker's GPU already held the mesh
    # (H,W,3) unit vectors to the eye per pixel when the G-buffer's normals are view-encoded, else None:
    # what decoding them needs (packing.unpack_normal_view), cropped with the G-buffer.
    to_eye: np.ndarray | None = None
    depth: np.ndarray | None = None  # (H,W) float32 view depth in world units, 0 off the surface
    position: np.ndarray | None = None  # (H,W,3) float32 world-space position, NaN off the surface
    # (H,W,3) float32 camera-space mean unoccluded direction, not normalised (images.bent_normals does it)
    bent: np.ndarray | None = None
    lod_level: int = 0  # 0: the mesh itself; k: the level of about triangles / 2**k (render/lod.py)
    lod_triangles: int = 0  # triangles rasterised
    pixels_per_triangle: float = float("nan")  # the full mesh's, estimated for this view (nan: not estimated)
    rays_traced: int = 0  # AO rays a CPU method traced (rtao's phased trace: cpu_methods.phased_ao); 0 on GL


_PER_PIXEL = ("gbuffer", "ao", "to_eye", "depth", "position", "bent")


def crop_result(result: RenderResult, crop: tuple[int, int]) -> RenderResult:
    """The centre of a guard-banded render: what the client asked to see."""
    gy, gx = crop
    if not (gy or gx):
        return result
    h, w = result.gbuffer.shape[:2]
    rows, cols = slice(gy, h - gy), slice(gx, w - gx)
    cropped = {k: None if (a := getattr(result, k)) is None else a[rows, cols].copy() for k in _PER_PIXEL}
    return dataclasses.replace(result, **cropped)


@dataclass(frozen=True)
class RasterSurface:
    """What the G-buffer pass wrote for a method that traces from the rasterised surface (Method.
    raster_surface): texels (H,W,2) uint32, row 0 at the top, of the float view depth's bits (world units
    along -z) and the triangle's own camera-space normal turned to the viewer, octahedral in 2 x 16 bits
    (packing.oct_decode16)."""

    texels: np.ndarray

    @property
    def depth(self) -> np.ndarray:
        return self.texels[..., 0].view(np.float32)

    @property
    def normal_code(self) -> np.ndarray:
        return self.texels[..., 1]


@dataclass(frozen=True)
class CpuAO:
    """What a CPU method (service/render/cpu_methods.py) gives the pipeline: AO (H,W) float32 in [0, 1], row
    0 at the top; bent normals (H,W,3) float32 in camera space when the job asked for them; the AO rays it
    traced (RenderResult.rays_traced); and the packed G-buffer its denoiser should be guided by, where it is
    not the drawn one (rtao over a level of detail: the surface it traced)."""

    ao: np.ndarray
    bent: np.ndarray | None = None
    rays: int = 0
    guide: np.ndarray | None = None
