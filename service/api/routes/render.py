"""Render routes: parse the form, hand over to service.request.run, shape the answer (JSON or one PNG)."""

from __future__ import annotations

import base64
import json
from typing import Any, Literal

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse, Response

from service.api.deps import (
    ERRORS,
    CacheDep,
    MeshFile,
    MetricsDep,
    ParamsField,
    PoolDep,
    RenderForm,
    SettingsDep,
    read_upload,
)
from service.api.forms import FormRoute
from service.api.schemas import BatchResponse, RenderResponse
from service.api.security import require_api_key
from service.render import images
from service.request import run
from service.request.errors import RequestError
from service.request.params import Formats, Output, RenderParams, parse_params
from service.scene.samples import SampleName, get_sample

router = APIRouter(dependencies=[Depends(require_api_key)], route_class=FormRoute)
# The outputs that have a PNG form (position is float only).
PngOutput = Literal[tuple(o for o in images.FORMATS if any(f.startswith("png") for f in images.FORMATS[o]))]  # type: ignore[misc]


async def _render(
    request: Request,
    params: str | None,
    mesh: MeshFile,
    settings: SettingsDep,
    pool: PoolDep,
    cache: CacheDep,
    metrics: MetricsDep,
    outputs: list[str] | None = None,
    file_format: str | None = None,
) -> list[dict[str, Any]]:
    p = parse_params(params)
    if outputs is not None:
        batch = "cameras" if p.cameras else "orbit" if p.orbit else "transforms" if p.transforms else None
        if batch:
            raise RequestError(
                422, ["params", batch], "a single-image route renders one view; use POST /v1/render for a batch"
            )
        if "outputs" in p.model_fields_set and p.outputs != outputs:
            raise RequestError(
                422,
                ["params", "outputs"],
                f"this route renders {outputs[0]!r} only but params ask for {p.outputs}: drop outputs, or use "
                f"POST /v1/render/{p.outputs[0]}.png, or POST /v1/render for several images",
            )
        p = single_output(p, outputs[0], file_format or "png")
    results = await run.render(
        p,
        await read_upload(mesh),
        settings=settings,
        pool=pool,
        cache=cache,
        disconnected=request.is_disconnected,
    )
    for res in results:
        metrics.observe_render(res["meta"]["method"], res["meta"]["timings_ms"])
    return results


def single_output(p: RenderParams, output: str, suffix: str) -> RenderParams:
    """The params of a single-image route: that output only, in a format its suffix allows."""
    named = p.formats.named()
    fmt = named.get(output)
    allowed = [f for f in images.FORMATS[output] if images.EXTENSIONS[f] == suffix]
    if not allowed:
        raise RequestError(
            422,
            ["path", "output"],
            f"{output} has no .{suffix} form: it can be {', '.join(images.FORMATS[output])}",
        )
    if fmt is not None and fmt not in allowed:
        raise RequestError(
            422,
            ["params", "formats", output],
            f"formats.{output} is {fmt}, but this route answers .{suffix}: use /v1/render/{output}."
            f"{images.EXTENSIONS[fmt]}",
        )
    formats = {output: fmt or allowed[0]}
    return p.model_copy(update={"outputs": [output], "formats": Formats(**formats)})


def to_json(result: dict[str, Any]) -> dict[str, Any]:
    return {
        "images": {k: base64.b64encode(v).decode("ascii") for k, v in result["images"].items()},
        "meta": result["meta"],
    }


@router.post(
    "/v1/render",
    dependencies=[RenderForm],
    response_model=RenderResponse | BatchResponse,
    responses=ERRORS,
    summary="Render AO, normal and depth as base64 PNGs with metadata",
)
async def render_json(
    request: Request,
    settings: SettingsDep,
    pool: PoolDep,
    cache: CacheDep,
    metrics: MetricsDep,
    mesh: MeshFile = None,
    params: ParamsField = None,
) -> JSONResponse:
    results = await _render(request, params, mesh, settings, pool, cache, metrics)
    body = [to_json(r) for r in results]
    p_is_batch = len(body) > 1 or _is_batch(params)
    return JSONResponse({"results": body} if p_is_batch else body[0])


def _is_batch(params: str | None) -> bool:
    try:
        raw = json.loads(params or "{}")
    except json.JSONDecodeError:
        return False
    return isinstance(raw, dict) and any(raw.get(k) is not None for k in ("cameras", "orbit", "transforms"))


def meta_headers(meta: dict[str, Any]) -> dict[str, str]:
    h = {
        f"X-SSAO-{k.replace('_', '-').title()}": str(meta[k])
        for k in ("near", "far", "radius", "method", "samples", "triangles", "width", "height")
    }
    h["X-SSAO-Mesh-Id"] = str(meta["mesh_id"])
    h["X-SSAO-Meta"] = json.dumps(meta, separators=(",", ":"))
    return h


@router.post(
    "/v1/render/{output}.png",
    dependencies=[RenderForm],
    response_class=Response,
    responses={
        200: {"content": {"image/png": {}}, "description": "the image; meta in X-SSAO-* headers"},
        **ERRORS,
    },
    summary="Render one image as image/png, metadata in X-SSAO-* headers",
)
async def render_png(
    request: Request,
    output: PngOutput,
    settings: SettingsDep,
    pool: PoolDep,
    cache: CacheDep,
    metrics: MetricsDep,
    mesh: MeshFile = None,
    params: ParamsField = None,
) -> Response:
    (result,) = await _render(request, params, mesh, settings, pool, cache, metrics, outputs=[output])
    return Response(result["images"][output], media_type="image/png", headers=meta_headers(result["meta"]))


@router.post(
    "/v1/render/{output}.npy",
    dependencies=[RenderForm],
    response_class=Response,
    responses={
        200: {"content": {"application/octet-stream": {}}, "description": "numpy.save bytes (float32)"},
        **ERRORS,
    },
    summary="Render one output as a float32 NPY array, metadata in X-SSAO-* headers",
)
async def render_npy(
    request: Request,
    output: Output,
    settings: SettingsDep,
    pool: PoolDep,
    cache: CacheDep,
    metrics: MetricsDep,
    mesh: MeshFile = None,
    params: ParamsField = None,
) -> Response:
    (result,) = await _render(request, params, mesh, settings, pool, cache, metrics, [output], "npy")
    return Response(
        result["images"][output], media_type=images.MEDIA_TYPES["npy"], headers=meta_headers(result["meta"])
    )


@router.post(
    "/v1/render/{output}.exr",
    dependencies=[RenderForm],
    response_class=Response,
    responses={200: {"content": {"image/x-exr": {}}, "description": "an OpenEXR file (float32)"}, **ERRORS},
    summary="Render one output as a float32 OpenEXR image, metadata in X-SSAO-* headers",
)
async def render_exr(
    request: Request,
    output: Output,
    settings: SettingsDep,
    pool: PoolDep,
    cache: CacheDep,
    metrics: MetricsDep,
    mesh: MeshFile = None,
    params: ParamsField = None,
) -> Response:
    (result,) = await _render(request, params, mesh, settings, pool, cache, metrics, [output], "exr")
    return Response(
        result["images"][output], media_type=images.MEDIA_TYPES["exr"], headers=meta_headers(result["meta"])
    )


@router.get("/v1/samples", summary="The built-in sample scenes")
async def samples() -> dict[str, list[dict[str, Any]]]:
    out = []
    for name in SampleName:
        s = get_sample(name)
        out.append(
            {
                "name": name.value,
                "triangles": s.geometry.triangles,
                "radius": s.radius,
                "camera": {"eye": s.eye, "target": s.target, "fov_y_deg": s.fov_y_deg},
            }
        )
    return {"samples": out}
