"""HTTP routes. Thin: parse and validate, hand over to service.api.render, shape the answer."""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, File, Form, Request, UploadFile
from fastapi.responses import JSONResponse, Response
from pydantic import ValidationError

from service import planning
from service.api import render
from service.api.errors import ApiError, params_validation_error
from service.api.schemas import BatchResponse, ErrorResponse, Health, Ready, RenderParams, RenderResponse
from service.api.security import require_api_key
from service.mesh_cache import MeshCache
from service.render.pool import RenderPool
from service.scene.samples import SampleName, get_sample
from service.settings import Settings

router = APIRouter(dependencies=[Depends(require_api_key)])
ops = APIRouter(tags=["operations"])  # health, readiness, metrics: open, for orchestrators and scrapers

PARAMS_DOC = (
    "JSON object (see the RenderParams schema): camera, width, height, radius, method, quality, samples, "
    "blur, near, far, normals, outputs, sample, mesh_id, cameras, orbit. Empty or absent: the sample scene."
)
ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorResponse, "description": why}
    for code, why in {
        400: "params is not valid JSON",
        401: "SSAO_API_KEYS is set and X-API-Key is missing or wrong",
        404: "mesh_id unknown or evicted",
        413: "upload over SSAO_MAX_UPLOAD_BYTES",
        415: "the body is not multipart/form-data",
        422: "a field or a limit is wrong; loc names it",
        503: "every worker busy and the queue full (Retry-After), or a worker lost",
        504: "the render passed the request deadline",
    }.items()
}


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_pool(request: Request) -> RenderPool:
    return request.app.state.pool


def get_cache(request: Request) -> MeshCache:
    return request.app.state.mesh_cache


SettingsDep = Annotated[Settings, Depends(get_settings)]
PoolDep = Annotated[RenderPool, Depends(get_pool)]
CacheDep = Annotated[MeshCache, Depends(get_cache)]
MeshFile = Annotated[UploadFile | None, File(description="OBJ, PLY, STL, OFF, GLB or single-file glTF")]
ParamsField = Annotated[str | None, Form(description=PARAMS_DOC)]


def parse_params(params: str | None) -> RenderParams:
    text = (params or "").strip() or "{}"
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ApiError(
            400, ["params"], f"params is not valid JSON: {exc.msg} at position {exc.pos}", "json_invalid"
        ) from None
    except (RecursionError, ValueError) as exc:  # absurd nesting, or an integer past Python's digit limit
        raise ApiError(400, ["params"], f"params is not valid JSON: {str(exc)[:120]}", "json_invalid") from None
    if not isinstance(raw, dict):
        raise ApiError(422, ["params"], "params must be a JSON object", "object_type")
    try:
        return RenderParams.model_validate(raw)
    except ValidationError as exc:
        raise params_validation_error(exc, ["params"]) from None


def _require_form(request: Request) -> None:
    ctype = request.headers.get("content-type", "")
    if ctype and not ctype.startswith(("multipart/form-data", "application/x-www-form-urlencoded")):
        raise ApiError(
            415,
            ["header", "Content-Type"],
            f"{ctype.split(';')[0]} is not accepted: send multipart/form-data with a `params` field "
            "(a JSON string) and an optional `mesh` file",
            "unsupported_media_type",
        )


async def _render(
    request: Request,
    params: str | None,
    mesh: UploadFile | None,
    settings: Settings,
    pool: RenderPool,
    cache: MeshCache,
    outputs: list[str] | None = None,
) -> list[dict[str, Any]]:
    _require_form(request)
    p = parse_params(params)
    if outputs is not None:
        if p.cameras or p.orbit:
            raise ApiError(
                422,
                ["params", "cameras" if p.cameras else "orbit"],
                "a single-image route renders one view; use POST /v1/render for a batch",
            )
        p = p.model_copy(update={"outputs": outputs})
    render.check_limits(p, settings)
    resolved = await render.resolve_geometry(p, mesh, cache, settings)
    jobs = planning.plan(p, resolved, settings, renderer=pool.renderer)
    return await render.run_jobs(request, pool, jobs, resolved)


@router.post(
    "/v1/render",
    response_model=RenderResponse | BatchResponse,
    responses=ERRORS,
    summary="Render AO, normal and depth as base64 PNGs with metadata",
)
async def render_json(
    request: Request,
    settings: SettingsDep,
    pool: PoolDep,
    cache: CacheDep,
    mesh: MeshFile = None,
    params: ParamsField = None,
) -> JSONResponse:
    results = await _render(request, params, mesh, settings, pool, cache)
    body = [render.to_json(r) for r in results]
    p_is_batch = len(body) > 1 or _is_batch(params)
    return JSONResponse({"results": body} if p_is_batch else body[0])


def _is_batch(params: str | None) -> bool:
    try:
        raw = json.loads(params or "{}")
    except json.JSONDecodeError:
        return False
    return isinstance(raw, dict) and (raw.get("cameras") is not None or raw.get("orbit") is not None)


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
    response_class=Response,
    responses={
        200: {"content": {"image/png": {}}, "description": "the image; meta in X-SSAO-* headers"},
        **ERRORS,
    },
    summary="Render one image as image/png, metadata in X-SSAO-* headers",
)
async def render_png(
    request: Request,
    output: Literal["ao", "normal", "depth"],
    settings: SettingsDep,
    pool: PoolDep,
    cache: CacheDep,
    mesh: MeshFile = None,
    params: ParamsField = None,
) -> Response:
    (result,) = await _render(request, params, mesh, settings, pool, cache, outputs=[output])
    return Response(result["images"][output], media_type="image/png", headers=meta_headers(result["meta"]))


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


@ops.get("/healthz", response_model=Health, summary="The process is up")
async def healthz() -> Health:
    return Health(status="ok")


@ops.get("/readyz", response_model=Ready, responses={503: {"model": Ready}}, summary="The pool is up")
async def readyz(pool: PoolDep) -> JSONResponse:
    info = next((w.info for w in pool.workers if w.info), {})
    body = Ready(
        status="ready" if pool.ready else "not ready",
        workers=pool.size,
        workers_alive=pool.alive,
        busy=pool.busy,
        queued=pool.queued,
        renderer=pool.renderer,
        gl_version=str(info.get("gl_version", "")),
    )
    return JSONResponse(body.model_dump(), status_code=200 if pool.ready else 503)


@ops.get("/metrics", response_class=Response, summary="Prometheus metrics")
async def metrics(request: Request) -> Response:
    from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

    return Response(generate_latest(request.app.state.metrics.registry), media_type=CONTENT_TYPE_LATEST)
