"""What a render request may ask for: ``RenderParams`` (the JSON of the ``params`` form field), its parsing
from text and the service's limits on it. No HTTP here: the API passes the field's text in."""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from service.render.auto import DEFAULT_TARGET_PSNR, SCREEN_REACH
from service.render.images import FORMATS
from service.render.job import DEFAULT_OUTPUTS, OUTPUTS
from service.render.methods import METHODS, QUALITIES
from service.render.packing import NORMAL_ENCODINGS
from service.request.errors import FieldError, RequestError, params_validation_error
from service.request.fields import Direction, Finite, Matrix3, Matrix4, Vec3
from service.request.transforms import Transforms
from service.scene import views
from service.scene.geometry import NORMAL_MODES
from service.scene.ground import GroundSpec
from service.scene.samples import DEFAULT_SAMPLE, SampleName
from service.settings import Settings

Output = Literal[OUTPUTS]  # type: ignore[valid-type]
MethodName = Literal[(*METHODS, "auto")]  # type: ignore[valid-type]
Quality = Literal[QUALITIES]  # type: ignore[valid-type]


class Intrinsics(BaseModel):
    """Pinhole intrinsics in pixels; column c's centre is at u = c + 0.5 (centred: cx = width/2)."""

    model_config = ConfigDict(extra="forbid")
    fx: Finite = Field(gt=0, description="focal length along x, in pixels")
    fy: Finite = Field(gt=0, description="focal length along y, in pixels")
    cx: Finite = Field(description="principal point x in pixels from the left edge (centred: width/2)")
    cy: Finite = Field(description="principal point y in pixels from the top edge (centred: height/2)")


class _Lens(BaseModel):
    model_config = ConfigDict(extra="forbid")
    fov_y_deg: Finite | None = Field(
        None, gt=0, lt=180, description="vertical field of view; default 45 when intrinsics are absent"
    )
    intrinsics: Intrinsics | None = Field(None, description="pinhole intrinsics in pixels, instead of fov_y_deg")
    projection: Literal["perspective", "orthographic"] = Field(
        "perspective",
        validate_default=True,
        description='"orthographic": parallel rays; give ortho_height instead of a fov',
    )
    ortho_height: Finite | None = Field(
        None,
        gt=0,
        validate_default=True,
        description="orthographic only: the world-space height the image spans (its width follows)",
    )

    @model_validator(mode="after")
    def _one_lens(self) -> _Lens:
        if self.fov_y_deg is not None and self.intrinsics is not None:
            raise FieldError("intrinsics", "give either fov_y_deg or intrinsics, not both")
        return self

    # Field validators (not the model's), so that the error's loc names the field.
    @field_validator("projection")
    @classmethod
    def _ortho_lens(cls, v: str, info: ValidationInfo) -> str:
        if v == "orthographic" and (info.data.get("fov_y_deg") is not None or info.data.get("intrinsics")):
            raise ValueError("an orthographic camera takes ortho_height, not fov_y_deg or intrinsics")
        return v

    @field_validator("ortho_height")
    @classmethod
    def _ortho_height(cls, v: float | None, info: ValidationInfo) -> float | None:
        orthographic = info.data.get("projection") == "orthographic"
        if orthographic and v is None:
            raise ValueError('"projection": "orthographic" needs ortho_height (world units the image spans)')
        if v is not None and not orthographic and "projection" in info.data:
            raise ValueError('ortho_height applies to "projection": "orthographic" only')
        return v

    def _intrinsics(self) -> views.Intrinsics | None:
        i = self.intrinsics
        return None if i is None else (i.fx, i.fy, i.cx, i.cy)


class LookAtCamera(_Lens):
    """A camera at ``eye`` looking at ``target``, ``up`` pointing up in the image."""

    eye: Vec3 = Field(description="camera position [x, y, z], world units")
    target: Vec3 = Field(description="the point the camera looks at [x, y, z]")
    up: Vec3 = Field((0.0, 1.0, 0.0), description="world direction that is up in the image; not parallel to the view")

    def spec(self) -> views.CameraSpec:
        return views.CameraSpec.look_at(
            self.eye, self.target, self.up, self.fov_y_deg, self._intrinsics(), self.projection, self.ortho_height
        )


class PoseCamera(_Lens):
    """A camera placed by its camera-to-world matrix."""

    camera_to_world: Matrix4 = Field(
        description="4x4 row-major camera-to-world (rigid), camera axes as `convention` says"
    )
    convention: Literal["opengl", "opencv"] = Field(
        "opengl",
        description='camera axes of the pose: "opengl" x right, y up, looking down -z; "opencv" (COLMAP) '
        "x right, y down, z forward",
    )

    @field_validator("camera_to_world", mode="before")
    @classmethod
    def _four_by_four(cls, v: Any) -> Any:
        # One message for a wrong shape, not one per row (a 3x3 rotation would report three times).
        if not isinstance(v, list | tuple):
            return v
        rows = all(isinstance(r, list | tuple) for r in v)
        if rows and len(v) == 4 and all(len(r) == 4 for r in v):
            return v
        got = f"{len(v)} rows of {'/'.join(sorted({str(len(r)) for r in v})) or 0}" if rows else f"a list of {len(v)}"
        raise ValueError(
            "must be a 4x4 row-major matrix: 4 rows of 4 numbers (a 3x3 rotation needs the translation column "
            f"and the row [0, 0, 0, 1]), got {got}"
        )

    def spec(self) -> views.CameraSpec:
        return views.CameraSpec.pose(
            self.camera_to_world,
            self.fov_y_deg,
            self._intrinsics(),
            self.convention,
            self.projection,
            self.ortho_height,
        )


class OpenCVCamera(BaseModel):
    """An OpenCV / COLMAP camera: x right, y down, z forward; pixel centres at integer coordinates."""

    model_config = ConfigDict(extra="forbid")
    convention: Literal["opencv"] = "opencv"
    K: Matrix3 = Field(
        description="3x3 camera matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels, OpenCV's pixel "
        "centres (column c's centre at u = c, so a centred cx = (width - 1) / 2)"
    )
    world_to_camera: Matrix4 = Field(description="4x4 rigid world-to-camera [R | t], OpenCV camera axes")

    def spec(self) -> views.CameraSpec:
        return views.CameraSpec.opencv(self.K, self.world_to_camera)


def _camera_kind(v: Any) -> str:
    if isinstance(v, dict):
        if "K" in v or "world_to_camera" in v:
            return "opencv"
        return "pose" if "camera_to_world" in v else "look_at"
    if isinstance(v, OpenCVCamera):
        return "opencv"
    return "pose" if isinstance(v, PoseCamera) else "look_at"


CameraSpec = Annotated[
    Annotated[LookAtCamera, Tag("look_at")]
    | Annotated[PoseCamera, Tag("pose")]
    | Annotated[OpenCVCamera, Tag("opencv")],
    Discriminator(_camera_kind),
]


class Orbit(BaseModel):
    """n views evenly around the mesh's bounding sphere at an elevation, turning about the request's up."""

    model_config = ConfigDict(extra="forbid")
    n: int = Field(24, ge=1, description="number of views, evenly spaced in azimuth")
    elevation_deg: Finite = Field(20.0, ge=-89, le=89, description="camera elevation above the horizon, degrees")
    distance: Finite | None = Field(None, gt=0, description="from the centre; default frames the sphere")
    fov_y_deg: Finite = Field(45.0, gt=0, lt=180, description="vertical field of view, degrees")
    first: int = Field(0, ge=0, description="render views first .. first+count-1 of the n (for chunking)")
    count: int | None = Field(None, ge=1, description="how many views from first; default: the rest")

    @model_validator(mode="after")
    def _slice(self) -> Orbit:
        if self.first >= self.n or (self.count is not None and self.first + self.count > self.n):
            raise FieldError(
                "first" if self.first >= self.n else "count",
                f"views {self.first}..{self.first + (self.count or 1) - 1} are outside the {self.n} (0..{self.n - 1})",
            )
        return self

    @property
    def views(self) -> range:
        return range(self.first, self.first + (self.count or self.n - self.first))


class Formats(BaseModel):
    """File format per output (service.render.images.FORMATS; the first is the default). png16 AO carries
    the float estimate (ao16 / 65535); npy and exr hold float32 arrays (depth: view depth in world units,
    0 off the surface; position: world space, NaN off the surface)."""

    model_config = ConfigDict(extra="forbid")
    ao: Literal[FORMATS["ao"]] | None = None  # type: ignore[valid-type]
    normal: Literal[FORMATS["normal"]] | None = None  # type: ignore[valid-type]
    depth: Literal[FORMATS["depth"]] | None = None  # type: ignore[valid-type]
    bent_normal: Literal[FORMATS["bent_normal"]] | None = None  # type: ignore[valid-type]
    position: Literal[FORMATS["position"]] | None = None  # type: ignore[valid-type]

    def named(self) -> dict[str, str]:
        return {k: v for k, v in self.model_dump().items() if v is not None}


class Ground(BaseModel):
    """A ground plane that shades the mesh (a finite quad, large enough for every AO the mesh can see)."""

    model_config = ConfigDict(extra="forbid")
    point: Vec3 | None = Field(None, description="a point of the plane; default: under the mesh's lowest point")
    normal: Vec3 = Field((0.0, 1.0, 0.0), description="the plane's up side; default: params.up")
    visible: bool = Field(True, description="false: it shades the mesh but no output shows it")

    def spec(self, up: tuple[float, float, float] = (0.0, 1.0, 0.0)) -> GroundSpec:
        """The plane, facing ``up`` (the request's) unless it names its own normal."""
        return GroundSpec(self.point, self.normal if "normal" in self.model_fields_set else up, self.visible)


class RenderParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    camera: CameraSpec | None = Field(
        None,
        description="the view; default: the sample's own, or for a mesh a look-at from the front (+z for Y up, -y "
        "for Z up), 30 degrees towards +x and 20 above, fov_y_deg 45, as close as the mesh fits with a 5% margin "
        "(meta.note gives the eye)",
    )
    up: Direction = Field(
        (0.0, 1.0, 0.0),
        description="the world's up direction, for files that are not Y up (glTF's): [0, 0, 1] for Z up (many "
        "STL and Blender exports). The default framing and orbit turn about it, a look-at camera without its "
        "own up and the ground without its own normal take it; a sample's own camera keeps its view",
    )
    cameras: list[CameraSpec] | None = Field(None, min_length=1, description="a batch: one result per camera")
    orbit: Orbit | None = Field(
        None, description="n views around the mesh, turning about up, instead of camera or cameras"
    )
    transforms: Transforms | None = Field(
        None, description="a nerfstudio / instant-ngp transforms.json as it is: one view per frame (a batch)"
    )
    width: int = Field(512, ge=1, description="image width in pixels (at most SSAO_MAX_SIDE)")
    height: int = Field(512, ge=1, description="image height in pixels (at most SSAO_MAX_SIDE)")
    radius: Finite | None = Field(
        None,
        gt=0,
        description=f"AO radius in world units; default 0.1 x bbox diagonal. Past {SCREEN_REACH:g} of the view's "
        'height at the mesh the default and "auto" choose rtao (screen-space methods miss most of its occluders; '
        "meta.note)",
    )
    method: MethodName | None = Field(  # type: ignore[valid-type]
        None,
        description='AO method; "auto" picks the cheapest one meeting target_psnr; default: the most accurate '
        "method the measured chart offers at no more than 1.5x the hemisphere's time (meta.note says which)",
    )
    quality: Quality | None = Field(
        None, description="preset naming a sample count; `samples` overrides; default: the method's default preset"
    )
    samples: int | None = Field(
        None, ge=1, description="samples (rays for rtao/reference) per pixel; overrides quality; default: the preset's"
    )
    target_psnr: Finite | None = Field(
        None,
        gt=0,
        description='method "auto" only: held-out PSNR (dB) the chosen method must reach; '
        f"default {DEFAULT_TARGET_PSNR:g}",
    )
    blur: bool = Field(True, description="the depth-aware blur after the AO pass")
    guard_band: Finite = Field(
        0.0,
        ge=0,
        le=0.5,
        description="extra frame on each side, as a fraction of the image, rendered so the AO sees occluders "
        "just off screen, then cropped from the outputs",
    )
    thickness: Finite | None = Field(
        None,
        ge=0,
        le=10,
        description='method "gtao" only: thin-occluder compensation (0 = off; default: the tuned value); larger '
        "values fade samples far in front of or behind the point sooner, against haloing behind thin objects",
    )
    normal_encoding: Literal[NORMAL_ENCODINGS] = Field(  # type: ignore[valid-type]
        "camera",
        description="how the G-buffer packs normals: camera-space x, y (z rebuilt >= 0) or relative to each "
        "pixel's view ray, which also keeps normals that face away from the optical axis; normal.png is "
        "camera space either way",
    )
    ao_resolution: Literal["full", "half"] | None = Field(
        None,
        description="half: the AO pass and its denoiser at half resolution, on every other texel of the "
        "G-buffer, brought up by an edge-aware upsample guided by it: about a quarter of their cost, for large "
        "images (screen-space methods within a few tenths of a dB at 384-512 pixels a side, 1-1.6 dB worse at "
        '128); full: every pixel; default: full for a named method, and for no method or "auto" whichever '
        "the measured chart chooses (with auto, half only for views of at least the chart's size a side); the "
        "reference always traces every pixel",
    )
    lod: Literal["auto", "off"] = Field(
        "auto",
        description="auto: screen-space methods (and rtao, from an eighth of the triangles on, its points still "
        "traced on the full mesh) rasterise a decimated copy of a mesh whose triangles in view are smaller than "
        "a few pixels (meta.lod says which); off: always the full mesh (thin features one or two triangles "
        "wide, pixel-exact silhouettes)",
    )
    near: Finite | None = Field(None, gt=0, description="near clip distance; default fitted to the mesh")
    far: Finite | None = Field(None, gt=0, description="far clip distance (depth.png's scale); default fitted")
    normals: Literal[NORMAL_MODES] = Field(  # type: ignore[valid-type]
        "auto",
        description="auto: the file's normals if it has them, else smooth split at crease_angle_deg; smooth: "
        "always computed so; flat: face normals",
    )
    crease_angle_deg: Finite = Field(
        30.0, ge=0, le=180, description="edges sharper than this keep separate normals on either side"
    )
    outputs: list[Output] = Field(
        default_factory=lambda: list(DEFAULT_OUTPUTS),
        min_length=1,
        description="which images to make (passes none of them needs are skipped): ao, normal, depth, "
        "bent_normal (the mean unoccluded direction, camera space, encoded like normal), position (world "
        "space, npy or exr only)",
    )
    formats: Formats = Field(default_factory=Formats, description='per output: {"ao": "png16", "depth": "npy"}')
    ground: Annotated[
        Annotated[bool, Tag("bool")] | Annotated[Ground, Tag("plane")],
        Discriminator(lambda v: "bool" if isinstance(v, bool) else "plane"),
    ] = Field(
        False, description="true: a floor under the mesh's lowest point (facing up), drawn and occluding; or a plane"
    )
    sample: SampleName | None = Field(
        None,
        description=f"a built-in scene instead of an uploaded mesh; default: {DEFAULT_SAMPLE.value} when no "
        "mesh is given",
    )
    mesh_id: str | None = Field(None, max_length=128, description="a mesh uploaded before to /v1/meshes")

    @model_validator(mode="after")
    def _consistent(self) -> RenderParams:
        if self.method == "auto" and (self.samples is not None or self.quality is not None):
            raise FieldError(
                "samples" if self.samples is not None else "quality",
                'method "auto" chooses the samples: give target_psnr, not samples or quality',
            )
        if self.target_psnr is not None and self.method != "auto":
            raise FieldError("target_psnr", f'target_psnr applies to method "auto" only, not "{self.method}"')
        if self.thickness is not None and self.method != "gtao":
            named = f'"{self.method}"' if self.method else "the default"
            raise FieldError("thickness", f'thickness applies to method "gtao" only, not {named}')
        if len(set(self.outputs)) != len(self.outputs):
            raise FieldError("outputs", f"outputs must not repeat a name: {self.outputs}")
        given = [k for k in ("camera", "cameras", "orbit", "transforms") if getattr(self, k) is not None]
        if len(given) > 1:
            raise FieldError(given[1], f"give one of camera, cameras, orbit or transforms, not {' and '.join(given)}")
        if self.near is not None and self.far is not None and self.near >= self.far:
            raise FieldError("near", f"near ({self.near:g}) must be less than far ({self.far:g})")
        if self.sample is not None and self.mesh_id is not None:
            raise FieldError("mesh_id", "give either sample or mesh_id, not both")
        return self

    def ao_resolutions(self, min_side: int, width: int, height: int) -> tuple[str, ...]:
        """The AO resolutions a chart choice (no method, or "auto") may take for a view of this request: the
        one asked for, else half too where the view is at least ``min_side`` pixels a side ("auto" asks for
        the chart's size, where half resolution was measured; the default for none, service/request/plan.py)."""
        if self.ao_resolution is not None:
            return (self.ao_resolution,)
        if min(width, height) >= min_side:
            return ("full", "half")
        return ("full",)


def parse_params(params: str | None) -> RenderParams:
    text = (params or "").strip() or "{}"
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RequestError(
            400, ["params"], f"params is not valid JSON: {exc.msg} at position {exc.pos}", "json_invalid"
        ) from None
    except (RecursionError, ValueError) as exc:  # absurd nesting, or an integer past Python's digit limit
        raise RequestError(400, ["params"], f"params is not valid JSON: {str(exc)[:120]}", "json_invalid") from None
    if not isinstance(raw, dict):
        raise RequestError(422, ["params"], "params must be a JSON object", "object_type")
    try:
        return RenderParams.model_validate(raw)
    except ValidationError as exc:
        raise params_validation_error(exc, ["params"], RenderParams) from None


def check_limits(p: RenderParams, s: Settings) -> None:
    for name in p.formats.named():
        if name not in p.outputs:
            raise RequestError(
                422, ["params", "formats", name], f"formats names {name}, which outputs does not ask for ({p.outputs})"
            )
    if p.width > s.max_side or p.height > s.max_side:
        side = "width" if p.width > s.max_side else "height"
        raise RequestError(422, ["params", side], f"{side} {getattr(p, side)} exceeds SSAO_MAX_SIDE={s.max_side}")
    gy, gx = views.guard_pixels(p.width, p.height, p.guard_band)
    if (p.width + 2 * gx) * (p.height + 2 * gy) > s.max_pixels and p.width * p.height <= s.max_pixels:
        raise RequestError(
            422,
            ["params", "guard_band"],
            f"{p.width}x{p.height} pixels with a guard band of {gx}x{gy} exceeds SSAO_MAX_PIXELS={s.max_pixels}",
        )
    if p.width * p.height > s.max_pixels:
        raise RequestError(
            422, ["params", "width"], f"{p.width}x{p.height} pixels exceeds SSAO_MAX_PIXELS={s.max_pixels}"
        )
    if p.samples is not None and (p.method in METHODS or p.method is None):
        setting = (
            ("SSAO_MAX_REFERENCE_RAYS", s.max_reference_rays)
            if p.method == "reference"
            else ("SSAO_MAX_SAMPLES", s.max_samples)
        )
        # The default method is chosen later (by the workers' hardware class): hold samples to what every
        # method the default may choose accepts.
        most = (
            METHODS[p.method].max_samples
            if p.method is not None
            else min(m.max_samples for m in METHODS.values() if m.name != "reference")
        )
        limit = min(setting[1], most)
        if p.samples > limit:
            which = p.method if p.method is not None else "the default method"
            raise RequestError(
                422,
                ["params", "samples"],
                f"samples {p.samples} exceeds the limit {limit} for {which} ({setting[0]}={setting[1]})",
            )
    n = len(p.cameras) if p.cameras else (len(p.orbit.views) if p.orbit else 1)
    where: list[str | int] = ["params", "cameras" if p.cameras else "orbit"]
    if p.transforms is not None:
        n, where = len(p.transforms.frames), ["params", "transforms", "frames"]
    if n > s.max_cameras:
        raise RequestError(422, where, f"{n} views exceeds SSAO_MAX_CAMERAS={s.max_cameras}")
    if p.transforms is not None and not ({"width", "height"} & p.model_fields_set):
        for i in range(len(p.transforms.frames)):  # frames render at the file's own size
            w, h = p.transforms.size(i, p.width, p.height)
            loc: list[str | int] = ["params", "transforms", "frames", i]
            if w > s.max_side or h > s.max_side:
                raise RequestError(
                    422, [*loc, "w" if w > s.max_side else "h"], f"{w}x{h} exceeds SSAO_MAX_SIDE={s.max_side}"
                )
            if w * h > s.max_pixels:
                raise RequestError(422, [*loc, "w"], f"{w}x{h} pixels exceeds SSAO_MAX_PIXELS={s.max_pixels}")
            gy, gx = views.guard_pixels(w, h, p.guard_band)
            if (w + 2 * gx) * (h + 2 * gy) > s.max_pixels:
                raise RequestError(
                    422,
                    ["params", "guard_band"],
                    f"frame {i}: {w}x{h} pixels with a guard band of {gx}x{gy} exceeds SSAO_MAX_PIXELS={s.max_pixels}",
                )
