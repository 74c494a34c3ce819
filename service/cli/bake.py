"""`ssao-service bake MESH`: per-vertex AO and an AO texture, in-process or on a server (`--url`), with a
progress bar; the files and bake.json go to --out-dir."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from service.cli.flags import UsageError, add_vector


def add_parser(sub: Any) -> None:
    b = sub.add_parser(
        "bake",
        help="bake per-vertex AO and an AO texture of a mesh (in-process, or on a server with --url)",
        description="Bake AO per vertex (vertex_ao.npy, mesh.ply) and in texture space (texture.png, mesh.glb); "
        "docs/bakes.md describes the fields.",
    )
    b.add_argument("mesh", help="mesh file (OBJ, PLY, STL, OFF, GLB, glTF)")
    b.add_argument("--outputs", default="vertex,texture", help="vertex, texture or both, comma-separated")
    b.add_argument("--texture-size", type=int, default=1024, metavar="N", help="texture side (default 1024)")
    b.add_argument("--samples", type=int, default=64, metavar="N", help="AO rays a texel or vertex (default 64)")
    b.add_argument("--radius", type=float, metavar="R", help="AO radius; default 0.1 x the bounding-box diagonal")
    b.add_argument("--uv", default="auto", choices=["auto", "file", "generate"], help="whose UVs (default auto)")
    b.add_argument("--margin", type=int, default=16, metavar="PX", help="texels of dilation around every chart")
    b.add_argument("--ground", action="store_true", help="an infinite floor under the mesh occludes too")
    add_vector(b, "--up", 3, "0,0,1", "the world's up, the floor's normal (default 0,1,0; 0,0,1 for a Z-up file)")
    b.add_argument("--bits", type=int, default=8, choices=[8, 16], help="bits a texel of texture.png")
    b.add_argument("--normals", default="auto", choices=["auto", "smooth", "flat"])
    b.add_argument("--denoise", action="store_true", help="filter over surface neighbours after tracing")
    b.add_argument("--out-dir", default="out", metavar="DIR", help="where the files go (default out)")
    b.add_argument("--url", help="bake on a running service instead of in-process")
    b.set_defaults(func=bake)


def _params(args: argparse.Namespace) -> dict[str, Any]:
    params: dict[str, Any] = {
        "outputs": [x.strip() for x in args.outputs.split(",") if x.strip()],
        "texture_size": args.texture_size,
        "samples": args.samples,
        "uv": args.uv,
        "margin_px": args.margin,
        "ground": args.ground,
        "bits": args.bits,
        "normals": args.normals,
        "denoise": args.denoise,
    }
    if args.radius is not None:
        params["radius"] = args.radius
    if args.up is not None:
        params["up"] = list(args.up)
    return params


def bake(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    params = _params(args)
    if args.url:
        from service.client import Client

        with Client(args.url, api_key=os.environ.get("SSAO_API_KEY")) as client:
            result = client.bake(params, mesh=args.mesh, progress=True)
        files, info = result["files"], result["status"]
    else:
        from tqdm import tqdm

        from service.request.bake_local import bake_local
        from service.settings import get_settings

        bar = tqdm(total=100, unit="%", bar_format="{l_bar}{bar}| {n:.0f}/100 [{elapsed}<{remaining}{postfix}]")

        def report(stage: str, fraction: float) -> None:
            bar.n = round(100 * fraction, 1)
            bar.set_postfix_str(stage, refresh=False)
            bar.refresh()

        try:
            payload = bake_local(params, args.mesh, get_settings(), report)
        except ValidationError as exc:
            first = exc.errors(include_url=False)[0]
            where = ".".join(str(x) for x in first["loc"])
            raise UsageError(f"{where}: {first['msg']}") from None
        finally:
            bar.close()
        files, info = payload["files"], {"info": payload["info"], "timings_ms": payload["timings_ms"]}
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        (out / name).write_bytes(data)
    (out / "bake.json").write_text(json.dumps(info, indent=2))
    print(f"wrote {', '.join(sorted(files))} and bake.json to {out}", file=sys.stderr)
    return 0
