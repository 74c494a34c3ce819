"""The render request's command-line flags: one for every RenderParams field, with its format, choices and
default in --help, and the flags turned back into the params JSON.

Scalar fields are described once, in service.request.params (description, default, choices), and their flags
are made from that. The camera, the batch and the orbit take several flags each (CAMERA_FLAGS, ...).
FIELD_FLAGS says which flag sets each field; a test checks that it names every field, so a new field
needs a flag to pass. To add a flag: add it in the group it belongs to below and say in FIELD_FLAGS which field
it sets; a value that is a vector goes through ``vector(n)`` and is named in VECTOR_FLAGS (so a negative first
number is not read as an option)."""

from __future__ import annotations

import argparse
import json
import typing
from enum import Enum
from pathlib import Path
from typing import Any, Literal

from pydantic.fields import FieldInfo

from service.request.errors import bare_type
from service.request.params import Orbit, RenderParams


class UsageError(Exception):
    """A mistake in the command line that argparse cannot see (exit status 2, one line)."""


# -- value formats -------------------------------------------------------------------------------------------
def vector(n: int, example: str) -> typing.Callable[[str], tuple[float, ...]]:
    def parse(text: str) -> tuple[float, ...]:
        try:
            parts = tuple(float(x) for x in text.replace(" ", "").split(","))
        except ValueError:
            parts = ()
        if len(parts) != n:
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, e.g. {example}; got {text!r}")
        return parts

    parse.__name__ = f"{n} numbers"  # what argparse names in "invalid ... value"
    return parse


VECTOR_FLAGS: set[str] = set()  # flags whose value may start with "-" (a negative coordinate)


def add_vector(group: Any, flag: str, n: int, example: str, help_: str, **kw: Any) -> None:
    VECTOR_FLAGS.add(flag)
    metavar = {3: "X,Y,Z", 4: "FX,FY,CX,CY", 9: "K00,K01,...,K22", 16: "M00,M01,...,M33"}.get(n, ",".join(["N"] * n))
    group.add_argument(flag, type=vector(n, example), metavar=metavar, help=help_, **kw)


def join_vectors(argv: list[str]) -> list[str]:
    """`--target -0.1,0,0` reads to argparse like an unknown option; pass it as `--target=-0.1,0,0`."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] in VECTOR_FLAGS and i + 1 < len(argv) and argv[i + 1].startswith("-"):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


# -- flags made from RenderParams' scalar fields -------------------------------------------------------------
def _choices(t: Any) -> list[str] | None:
    if typing.get_origin(t) is Literal:
        return [str(a) for a in typing.get_args(t)]
    if isinstance(t, type) and issubclass(t, Enum):
        return [str(m.value) for m in t]
    return None


def _limits(info: FieldInfo) -> str:
    words = []
    for m in info.metadata:
        for attr, sign in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
            if getattr(m, attr, None) is not None:
                words.append(f"{sign} {getattr(m, attr)}")
    return f"; {' and '.join(words)}" if words else ""


def _default(info: FieldInfo) -> str:
    if info.default_factory is not None:
        return ",".join(map(str, info.default_factory()))  # type: ignore[call-arg]
    if info.default is None:
        return "the service's choice"
    return str(info.default)


def _help(name: str, info: FieldInfo, extra: str = "") -> str:
    text = (info.description or name.replace("_", " ")).replace("%", "%%")
    if info.default is None and "default" in text:
        return f"{text}{extra}{_limits(info)}"  # the description says what happens when it is absent
    return f"{text}{extra}{_limits(info)} (default: {_default(info)})"


def _scalar(group: Any, name: str, flag: str | None = None) -> None:
    info = RenderParams.model_fields[name]
    t = bare_type(info.annotation)
    choices = _choices(t)
    kind = {int: (int, "N"), float: (float, "FLOAT"), str: (str, "TEXT")}.get(t, (str, "TEXT"))
    group.add_argument(
        flag or "--" + name.replace("_", "-"),
        dest=name,
        type=str if choices else kind[0],
        choices=choices,
        metavar=None if choices else kind[1],
        default=None,  # absent: the service's default applies (shown in the help)
        help=_help(name, info),
    )


SCALARS = (
    "width",
    "height",
    "method",
    "quality",
    "samples",
    "radius",
    "target_psnr",
    "thickness",
    "guard_band",
    "normal_encoding",
    "ao_resolution",
    "lod",
    "near",
    "far",
    "normals",
    "crease_angle_deg",
)

# Which flag sets each RenderParams field (a test checks that every field is here).
FIELD_FLAGS: dict[str, str] = {name: "--" + name.replace("_", "-") for name in SCALARS} | {
    "camera": "--eye/--target/--fov/--intrinsics/--ortho-height, or --camera-to-world/--convention, "
    "or --opencv-K/--world-to-camera",
    "up": "--up",
    "cameras": "--cameras",
    "transforms": "--transforms",
    "formats": "--format",
    "ground": "--ground/--ground-invisible",
    "orbit": "--orbit/--elevation/--distance/--first/--count",
    "blur": "--no-blur",
    "outputs": "--outputs",
    "sample": "--sample",
    "mesh_id": "--mesh-id",
}


def _output_format(text: str) -> tuple[str, str]:
    name, sep, fmt = text.partition("=")
    if not sep or not name.strip() or not fmt.strip():
        raise argparse.ArgumentTypeError(f"expected OUTPUT=FORMAT, e.g. ao=png16 or depth=npy; got {text!r}")
    return name.strip(), fmt.strip()


def add_render_flags(parser: argparse.ArgumentParser) -> None:
    scene = parser.add_argument_group("scene (a mesh file, a built-in sample or a mesh cached on the server)")
    _scalar(scene, "sample")
    scene.add_argument(
        "--mesh-id", dest="mesh_id", metavar="ID", help="a mesh uploaded before to the server's /v1/meshes (--url only)"
    )
    _scalar(scene, "normals")
    _scalar(scene, "crease_angle_deg")

    camera = parser.add_argument_group(
        "camera (look-at: --eye and --target; or --camera-to-world; default: a sample's own, or the mesh framed from "
        "the front, a little to the right and above)"
    )
    add_vector(camera, "--eye", 3, "0.3,0.2,0.3", "camera position in world units")
    add_vector(camera, "--target", 3, "0,0.1,0", "the point looked at (default: 0,0,0 with --eye)")
    add_vector(
        camera,
        "--up",
        3,
        "0,0,1",
        "the world's up (default: 0,1,0; 0,0,1 for a Z-up file): up in the image of --eye's look-at, the "
        "default framing's and --orbit's axis, the --ground's normal",
    )
    add_vector(
        camera,
        "--camera-to-world",
        16,
        "1,0,0,0,0,1,0,0,0,0,1,3,0,0,0,1",
        "4x4 row-major camera-to-world matrix, OpenGL camera (x right, y up, looking down -z), instead of a look-at",
    )
    camera.add_argument(
        "--fov",
        type=float,
        metavar="DEG",
        help="vertical field of view in degrees, > 0 and < 180 (default: 45; with --orbit too)",
    )
    add_vector(
        camera,
        "--intrinsics",
        4,
        "443,443,256,256",
        "pinhole intrinsics in pixels instead of --fov (centred principal point: cx = width/2, cy = height/2)",
    )
    camera.add_argument(
        "--convention",
        choices=["opengl", "opencv"],
        help="camera axes of --camera-to-world: opengl (x right, y up, looking down -z) or opencv / COLMAP "
        "(x right, y down, z forward) (default: opengl)",
    )
    camera.add_argument(
        "--ortho-height",
        type=float,
        metavar="FLOAT",
        help="an orthographic camera (with --eye or --camera-to-world): the world height the image spans, > 0",
    )
    add_vector(
        camera,
        "--opencv-K",
        9,
        "600,0,319.5,0,600,239.5,0,0,1",
        "OpenCV / COLMAP camera matrix K, row-major (pixel centres at integer coordinates), with "
        "--world-to-camera instead of a look-at",
    )
    add_vector(
        camera,
        "--world-to-camera",
        16,
        "1,0,0,0,0,1,0,0,0,0,1,3,0,0,0,1",
        "OpenCV / COLMAP 4x4 row-major world-to-camera (x right, y down, z forward), with --opencv-K",
    )

    batch = parser.add_argument_group("several views (one result folder entry per view: 000_ao.png, ...)")
    batch.add_argument(
        "--cameras", metavar="FILE.json", help='a JSON list of cameras, each as "camera" in the params JSON'
    )
    batch.add_argument(
        "--transforms",
        metavar="FILE.json",
        help="a nerfstudio / instant-ngp transforms.json: one view per frame, at the file's w x h unless "
        "--width/--height say otherwise",
    )
    orbit = Orbit.model_fields
    batch.add_argument("--orbit", type=int, metavar="N", help=f"{orbit['n'].description}, around the mesh")
    batch.add_argument("--elevation", type=float, metavar="DEG", help=_help("elevation_deg", orbit["elevation_deg"]))
    batch.add_argument("--distance", type=float, metavar="FLOAT", help=_help("distance", orbit["distance"]))
    batch.add_argument("--first", type=int, metavar="I", help=_help("first", orbit["first"]))
    batch.add_argument("--count", type=int, metavar="N", help=_help("count", orbit["count"]))

    image = parser.add_argument_group("image")
    _scalar(image, "width")
    _scalar(image, "height")
    outputs = RenderParams.model_fields["outputs"]
    image.add_argument(
        "--outputs",
        metavar="LIST",
        help=f"comma-separated: {outputs.description} (default: {_default(outputs)})",
    )
    image.add_argument(
        "--format",
        action="append",
        type=_output_format,
        metavar="OUTPUT=FORMAT",
        help="a file format per output, repeatable: ao=png8|png16|npy|exr, normal=png8|npy|exr, "
        "depth=png16|npy|exr, bent_normal=png8|npy|exr, position=npy|exr (default: the first of each)",
    )
    image.add_argument(
        "--ground", action="store_true", help="a floor under the mesh's lowest point (facing --up), drawn and occluding"
    )
    image.add_argument(
        "--ground-invisible", action="store_true", help="the floor shades the mesh but no output shows it"
    )
    _scalar(image, "guard_band")

    ao = parser.add_argument_group("ambient occlusion")
    for name in ("method", "quality", "samples", "radius", "target_psnr", "thickness", "normal_encoding"):
        _scalar(ao, name)
    for name in ("ao_resolution", "lod"):
        _scalar(ao, name)
    blur = RenderParams.model_fields["blur"]
    ao.add_argument("--no-blur", action="store_true", help=f"skip {blur.description}")

    clip = parser.add_argument_group("depth range")
    _scalar(clip, "near")
    _scalar(clip, "far")


def params_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The params JSON the flags describe: only what was given, so the service's defaults apply to the rest."""
    p: dict[str, Any] = {name: getattr(args, name) for name in SCALARS if getattr(args, name) is not None}
    if args.sample is not None:
        p["sample"] = args.sample
    if args.mesh_id is not None:
        p["mesh_id"] = args.mesh_id
    if args.no_blur:
        p["blur"] = False
    if args.outputs is not None:
        p["outputs"] = [x.strip() for x in args.outputs.split(",") if x.strip()]
    lens: dict[str, Any] = {}
    if args.intrinsics is not None:
        lens["intrinsics"] = dict(zip(("fx", "fy", "cx", "cy"), args.intrinsics, strict=True))
    elif args.fov is not None:
        lens["fov_y_deg"] = args.fov
    if args.ortho_height is not None:
        if lens:
            raise UsageError("--ortho-height is an orthographic camera: give it without --fov or --intrinsics")
        lens = {"projection": "orthographic", "ortho_height": args.ortho_height}
    if args.opencv_K is not None or args.world_to_camera is not None:
        if args.opencv_K is None or args.world_to_camera is None:
            raise UsageError("--opencv-K and --world-to-camera go together")
        if args.eye is not None or args.camera_to_world is not None or lens:
            raise UsageError("--opencv-K/--world-to-camera is a whole camera: no --eye, --camera-to-world or lens")
        k, m = list(args.opencv_K), list(args.world_to_camera)
        p["camera"] = {
            "convention": "opencv",
            "K": [k[i : i + 3] for i in range(0, 9, 3)],
            "world_to_camera": [m[i : i + 4] for i in range(0, 16, 4)],
        }
    elif args.camera_to_world is not None:
        if args.eye is not None or args.target is not None:
            raise UsageError("give --camera-to-world or --eye/--target, not both")
        m = list(args.camera_to_world)
        p["camera"] = {"camera_to_world": [m[i : i + 4] for i in range(0, 16, 4)], **lens}
        if args.convention is not None:
            p["camera"]["convention"] = args.convention
    elif args.eye is not None:
        camera: dict[str, Any] = {"eye": list(args.eye), "target": list(args.target or (0.0, 0.0, 0.0))}
        p["camera"] = {**camera, **lens}
    elif args.target is not None:
        raise UsageError("--target needs --eye (where the camera is)")
    if args.up is not None:
        p["up"] = list(args.up)
    if args.convention is not None and args.camera_to_world is None:
        raise UsageError("--convention gives the axes of --camera-to-world")
    if args.cameras is not None:
        p["cameras"] = _read_cameras(args.cameras)
    if args.transforms is not None:
        p["transforms"] = _read_json(args.transforms, "--transforms")
    if args.format:
        p["formats"] = dict(args.format)
    if args.ground or args.ground_invisible:
        p["ground"] = {"visible": False} if args.ground_invisible else True
    orbit_flags = {"elevation_deg": args.elevation, "distance": args.distance, "first": args.first}
    orbit_flags["count"] = args.count
    if args.orbit is not None:
        p["orbit"] = {"n": args.orbit, **{k: v for k, v in orbit_flags.items() if v is not None}}
        if args.fov is not None:
            p["orbit"]["fov_y_deg"] = args.fov
    elif any(v is not None for v in orbit_flags.values()):
        raise UsageError("--elevation, --distance, --first and --count need --orbit N")
    return p


def _read_json(path: str, flag: str) -> Any:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(f"{flag}: cannot read {path}: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:
        raise UsageError(f"{flag}: {path} is not valid JSON: {exc.msg} at line {exc.lineno}") from None


def _read_cameras(path: str) -> list[Any]:
    cameras = _read_json(path, "--cameras")
    if not isinstance(cameras, list):
        raise UsageError(f"--cameras: {path} must hold a JSON list of cameras")
    return cameras
