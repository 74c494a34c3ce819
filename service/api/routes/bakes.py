"""Bake routes: ``POST /v1/bakes`` queues a bake (per-vertex AO, an AO texture), ``GET`` its status and files,
``DELETE`` cancels or forgets it. The job store is service.request.bakes; the work, service.render.bake."""

from __future__ import annotations

import json
from contextlib import asynccontextmanager
from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, FastAPI, Form, Request, Response
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field, ValidationError
from starlette.concurrency import run_in_threadpool

from service.api.deps import CacheDep, MeshFile, SettingsDep
from service.api.forms import FormRoute, form_fields
from service.api.schemas import ErrorResponse
from service.api.security import require_api_key
from service.render.bake import BakeOptions
from service.render.bake_worker import BakeJob
from service.request import bakes as store_module
from service.request.bakes import FILE_NAMES, OUTPUT_FILES, BakeParams, BakeRecord, BakeStore
from service.request.errors import RequestError, params_validation_error
from service.request.resolve import Upload, parse_mesh
from service.scene.bake_source import load_bake_source
from service.scene.geometry import MeshError
from service.scene.views import default_radius

router = APIRouter(prefix="/v1/bakes", tags=["bakes"], dependencies=[Depends(require_api_key)], route_class=FormRoute)
BakeForm = Depends(form_fields(files=("mesh",), texts=("params",)))

MEDIA_TYPES = {
    "vertex_ao.npy": "application/octet-stream",
    "texture.png": "image/png",
    "mesh.glb": "model/gltf-binary",
    "mesh.ply": "application/octet-stream",
}
ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorResponse, "description": why}
    for code, why in {
        400: "params is not valid JSON",
        401: "SSAO_API_KEYS is set and X-API-Key is missing or wrong",
        404: "unknown bake id (never made here, expired or forgotten) or unknown mesh_id",
        409: "the bake has not finished (or did not succeed): its files do not exist yet",
        413: "upload over SSAO_MAX_UPLOAD_BYTES",
        415: "the body is neither multipart/form-data nor (where the route takes params) application/json",
        422: "a field or a limit is wrong (loc names it): no UVs with uv 'file', texture_size over the limit, ...",
        429: "too many bakes queued: try again after Retry-After seconds",
        503: "the bake service is not running",
    }.items()
}
PARAMS_DOC = (
    "JSON object (the BakeParams schema): outputs, texture_size, samples, radius, uv, margin_px, ground, bits, "
    "mesh_id, normals, crease_angle_deg, denoise, seed. Absent fields take their defaults."
)


class BakeAccepted(BaseModel):
    bake_id: str
    status: str
    status_url: str


class BakeStatus(BaseModel):
    bake_id: str
    status: Literal["queued", "running", "done", "failed", "cancelled"]
    progress: float = Field(description="0..1; rises with the rays traced")
    stage: str = Field(description="queued, prepare, atlas, trace, dilate, encode, done, retrying, cancelling, ...")
    eta_s: float | None = Field(description="estimated seconds left while running, from the progress so far")
    error: str | None
    result: dict[str, str] | None = Field(description="file name -> URL, once done")
    params: BakeParams
    info: dict[str, Any] = Field(description="vertices, triangles, radius, uv, texels, rays, coverage, ...")
    timings_ms: dict[str, float]
    attempts: int = Field(description="2 when the first worker died and the bake ran again")
    created_at: str
    expires_in_s: float | None = Field(description="when a finished bake and its files are forgotten")


async def get_store(request: Request) -> BakeStore:  # a coroutine, as service.api.deps' getters
    return request.app.state.bakes


StoreDep = Annotated[BakeStore, Depends(get_store)]


def install(app: FastAPI) -> None:
    """Add the bake routes and the job store to an app (the store starts and stops with the app)."""
    from prometheus_client import Gauge

    store = BakeStore.from_settings(app.state.settings)
    app.state.bakes = store
    app.include_router(router)
    registry = app.state.metrics.registry  # read at scrape time, never stale
    Gauge("ssao_bakes_queued", "Bakes waiting for a bake worker", registry=registry).set_function(lambda: store.queued)
    Gauge("ssao_bakes_running", "Bakes running now", registry=registry).set_function(lambda: store.running)
    Gauge("ssao_bakes_kept", "Bakes remembered (any status)", registry=registry).set_function(lambda: len(store))
    Gauge("ssao_bake_worker_deaths", "Bake workers lost mid-bake so far", registry=registry).set_function(
        lambda: store.restarts
    )
    inner = app.router.lifespan_context

    @asynccontextmanager
    async def lifespan(a: FastAPI):  # type: ignore[no-untyped-def]
        async with inner(a) as state:
            await store.start()
            try:
                yield state
            finally:
                await store.close()

    app.router.lifespan_context = lifespan


def _parse(params: str | None) -> BakeParams:
    text = (params or "").strip() or "{}"
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RequestError(
            400, ["params"], f"params is not valid JSON: {exc.msg} at position {exc.pos}", "json_invalid"
        ) from None
    except (RecursionError, ValueError) as exc:
        raise RequestError(400, ["params"], f"params is not valid JSON: {str(exc)[:120]}", "json_invalid") from None
    if not isinstance(raw, dict):
        raise RequestError(422, ["params"], "params must be a JSON object", "object_type")
    try:
        return BakeParams.model_validate(raw)
    except ValidationError as exc:
        raise params_validation_error(exc, ["params"], BakeParams) from None


def _unknown(bake_id: str) -> RequestError:
    return RequestError(
        404,
        ["path", "bake_id"],
        f"bake {bake_id} is not known here: never made, expired (SSAO_BAKE_TTL_S) or forgotten",
        "unknown_bake",
    )


def status_body(rec: BakeRecord, store: BakeStore) -> dict[str, Any]:
    result = None
    if rec.status == "done":
        result = {name: f"/v1/bakes/{rec.bake_id}/{name}" for name in rec.files}
    return BakeStatus(
        bake_id=rec.bake_id,
        status=rec.status,  # type: ignore[arg-type]
        progress=round(rec.progress, 4),
        stage=rec.stage,
        eta_s=rec.eta_s(),
        error=rec.error,
        result=result,
        params=BakeParams.model_validate(rec.params),
        info=rec.info,
        timings_ms=rec.timings_ms,
        attempts=rec.attempts,
        created_at=datetime.fromtimestamp(rec.created_at, UTC).isoformat(timespec="milliseconds"),
        expires_in_s=store.expires_in_s(rec),
    ).model_dump(mode="json")


@router.post(
    "",
    status_code=202,
    dependencies=[BakeForm],
    response_model=BakeAccepted,
    responses=ERRORS,
    summary="Queue a bake: per-vertex AO and/or an AO texture in the mesh's UV space",
)
async def create_bake(
    request: Request,
    settings: SettingsDep,
    cache: CacheDep,
    store: StoreDep,
    mesh: MeshFile = None,
    params: Annotated[str | None, Form(description=PARAMS_DOC)] = None,
) -> JSONResponse:
    p = _parse(params)
    store_module.check_params(p, settings)
    if mesh is not None and p.mesh_id is not None:
        raise RequestError(422, ["params", "mesh_id"], "give a mesh file or params.mesh_id, not both")
    if mesh is None and p.mesh_id is None:
        raise RequestError(422, ["body", "mesh"], "a bake needs a mesh: a `mesh` file or params.mesh_id", "missing")
    if mesh is not None:
        data, filename = await mesh.read(), mesh.filename
    else:
        assert p.mesh_id is not None
        kept = store.sources.get(p.mesh_id)
        if kept is None:
            raise RequestError(
                404,
                ["params", "mesh_id"],
                f"mesh {p.mesh_id} is not kept here for bakes (never uploaded to /v1/meshes on this replica, "
                "or evicted): upload it again, or send the file with the bake",
                "unknown_mesh",
            )
        data, filename = kept.data, kept.filename
        if (kept.normals, kept.crease_angle_deg) != (p.normals, p.crease_angle_deg):
            p = p.model_copy(update={"normals": kept.normals, "crease_angle_deg": kept.crease_angle_deg})
    # The render path's parse: validation, precise errors, the cache (so renders of this mesh skip the parse)
    # and the same Geometry a render would see, whose diagonal sets the default radius.
    g = await parse_mesh(Upload(data, filename), p.normals, p.crease_angle_deg, cache, settings)
    try:
        source = await run_in_threadpool(load_bake_source, data, filename, p.normals, p.crease_angle_deg)
    except MeshError as exc:
        raise RequestError(422, ["body", "mesh"], str(exc), "invalid_mesh") from None
    store_module.check_source(p, source, settings)
    store.sources.remember(g.mesh_id, data, filename, p.normals, p.crease_angle_deg)
    radius = p.radius if p.radius is not None else default_radius(g)
    options = BakeOptions(
        outputs=tuple(p.outputs),
        texture_size=p.texture_size,
        samples=p.samples,
        radius=float(radius),
        margin_px=p.margin_px,
        ground=p.ground,
        up=tuple(p.up),
        denoise=p.denoise,
        seed=p.seed,
    )
    key = request.headers.get("x-ssao-route-key") or request.headers.get("x-ssao-mesh-id")
    bake_id = store_module.new_bake_id(key)
    job = BakeJob(bake_id, source, options, uv=p.uv, bits=p.bits)
    params_used = {**p.model_dump(mode="json"), "mesh_id": g.mesh_id, "radius": float(radius)}
    rec = store.submit(bake_id, params_used, job)
    url = f"/v1/bakes/{bake_id}"
    return JSONResponse(
        BakeAccepted(bake_id=bake_id, status=rec.status, status_url=url).model_dump(),
        status_code=202,
        headers={"Location": url, "X-SSAO-Mesh-Id": g.mesh_id},
    )


@router.get("/{bake_id}", response_model=BakeStatus, responses=ERRORS, summary="A bake's status, progress and files")
async def get_bake(bake_id: str, store: StoreDep) -> JSONResponse:
    rec = store.get(bake_id)
    if rec is None:
        raise _unknown(bake_id)
    return JSONResponse(status_body(rec, store))


@router.delete(
    "/{bake_id}",
    status_code=204,
    responses={202: {"model": BakeStatus, "description": "cancellation under way (or done)"}, **ERRORS},
    summary="Cancel a queued or running bake (202), or forget a finished one and its files (204)",
)
async def delete_bake(bake_id: str, store: StoreDep) -> Response:
    rec = store.get(bake_id)
    if rec is None:
        raise _unknown(bake_id)
    if rec.status in ("queued", "running"):
        store.cancel(bake_id)
        return JSONResponse(status_body(rec, store), status_code=202)
    store.forget(bake_id)
    return Response(status_code=204)


@router.get(
    "/{bake_id}/{name}",
    response_class=Response,
    responses={
        200: {
            "content": {t: {} for t in sorted(set(MEDIA_TYPES.values()))},
            "description": "vertex_ao.npy: float32 per vertex in the file's order; texture.png: gray 8/16-bit; "
            "mesh.glb: occlusionTexture; mesh.ply: AO as vertex colours",
        },
        **ERRORS,
    },
    summary="One file of a finished bake",
)
async def get_bake_file(bake_id: str, name: Literal[FILE_NAMES], store: StoreDep) -> Response:  # type: ignore[valid-type]
    rec = store.get(bake_id)
    if rec is None:
        raise _unknown(bake_id)
    if rec.status != "done":
        raise RequestError(
            409,
            ["path", "name"],
            f"bake {bake_id} is {rec.status}" + (f" ({rec.error})" if rec.error else "") + ": it has no files",
            "not_done",
        )
    data = rec.files.get(name)
    if data is None:
        output = next(k for k, names in OUTPUT_FILES.items() if name in names)
        raise RequestError(
            404,
            ["path", "name"],
            f"{name} comes with the {output!r} output, which this bake did not ask for",
            "no_output",
        )
    return Response(
        data,
        media_type=MEDIA_TYPES[name],
        headers={"Content-Disposition": f'attachment; filename="{name}"'},
    )
