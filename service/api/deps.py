"""Every FastAPI dependency in one place: the app's state (settings, pool, mesh cache, metrics) and the
shapes of the multipart form fields."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, File, Form, Request, UploadFile

from service.api.forms import form_fields
from service.api.metrics import Metrics
from service.api.schemas import ErrorResponse
from service.render.pool import RenderPool
from service.request.mesh_cache import MeshCache
from service.request.resolve import Upload
from service.settings import Settings


# The getters are coroutines: FastAPI runs a plain `def` dependency in its thread pool, a hop for every
# one of them in every request; an attribute read needs no thread.
async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_pool(request: Request) -> RenderPool:
    return request.app.state.pool


async def get_cache(request: Request) -> MeshCache:
    return request.app.state.mesh_cache


async def get_metrics(request: Request) -> Metrics:
    return request.app.state.metrics


SettingsDep = Annotated[Settings, Depends(get_settings)]
PoolDep = Annotated[RenderPool, Depends(get_pool)]
CacheDep = Annotated[MeshCache, Depends(get_cache)]
MetricsDep = Annotated[Metrics, Depends(get_metrics)]

PARAMS_DOC = (
    "JSON object: the RenderParams schema (components/schemas/RenderParams): camera, width, height, method, "
    "radius, outputs and the rest. Empty or absent: the built-in still-life sample."
)
MeshFile = Annotated[UploadFile | None, File(description="OBJ, PLY, STL, OFF, GLB or single-file glTF")]
ParamsField = Annotated[str | None, Form(description=PARAMS_DOC)]


# The render form: one optional `mesh` file and one optional `params` text field, nothing else (a 422 names a
# stray field such as `-F file=@scene.obj`). Routes taking it use route_class=FormRoute (service.api.forms).
RenderForm = Depends(form_fields(files=("mesh",), texts=("params",)))


async def read_upload(mesh: UploadFile | None) -> Upload | None:
    return None if mesh is None else Upload(await mesh.read(), mesh.filename)


ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorResponse, "description": why}
    for code, why in {
        400: "params is not valid JSON, or the multipart body is malformed or cut short",
        401: "SSAO_API_KEYS is set and X-API-Key is missing or wrong",
        404: "mesh_id unknown or evicted",
        413: "upload over SSAO_MAX_UPLOAD_BYTES",
        415: "the body is neither multipart/form-data nor (where the route takes params) application/json",
        422: "a field or a limit is wrong, or a form field other than those named; loc names it",
        503: "every worker busy and the queue full (Retry-After), or a worker lost",
        504: "the render passed the request deadline",
    }.items()
}
