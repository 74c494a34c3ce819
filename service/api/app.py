"""FastAPI app factory: settings, the render pool and the mesh cache live in the app's lifespan."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi_offline import FastAPIOffline

from service import __version__
from service.api import errors
from service.api.forms import JSON_FIELD
from service.api.headers import HtmlSecurityHeaders
from service.api.metrics import Metrics
from service.api.middleware import BodyLimit, RequestContext
from service.api.routes import bakes, meshes, ops, render, viewer
from service.render.pool import RenderPool
from service.request import resolve
from service.request.mesh_cache import MeshCache
from service.request.params import RenderParams
from service.settings import Settings, get_settings


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    metrics = Metrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        pool = RenderPool(
            size=settings.workers,
            queue_size=settings.queue_size,
            job_timeout_s=settings.request_timeout_s,
            start_timeout_s=settings.worker_start_timeout_s,
            mesh_cache=settings.worker_mesh_cache,
            lp_num_threads=settings.llvmpipe_threads(),
            on_event=metrics.on_pool_event,
            nice=settings.worker_nice,
        )
        app.state.pool = pool
        metrics.bind(pool, app.state.mesh_cache)
        # the workers start (EGL, their kernels) while this process compiles its own upload kernel
        await asyncio.gather(pool.start(), asyncio.to_thread(resolve.warm_up))
        try:
            yield
        finally:
            await pool.close()

    # FastAPIOffline (fastapi-offline, MIT) is FastAPI with /docs and /redoc served from Swagger UI's and
    # Redoc's files inside that package: they work with no network (FastAPI's own load them from a CDN).
    app = FastAPIOffline(
        title="ssao-service",
        version=__version__,
        summary="Screen-space ambient occlusion, normal and depth images of a triangle mesh",
        lifespan=lifespan,
        # /v1/render/ is a clear 404 naming /v1/render, not a 307 with an empty body that curl shows as nothing.
        redirect_slashes=False,
        # No badge fetched from the online validator: the docs page asks nothing of any other host.
        swagger_ui_parameters={"validatorUrl": None},
    )
    app.state.settings = settings
    app.state.mesh_cache = MeshCache(settings.mesh_cache_bytes)
    app.state.metrics = metrics
    errors.install(app)
    app.include_router(render.router)
    app.include_router(meshes.router)
    bakes.install(app)
    app.include_router(ops.router)
    viewer.install(app)
    # Middleware added last runs first: request id and metrics wrap everything, the 413 included.
    app.add_middleware(BodyLimit, max_bytes=settings.max_upload_bytes)
    app.add_middleware(HtmlSecurityHeaders)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST", "DELETE"],
            allow_headers=["*"],
            expose_headers=["X-Request-ID", "X-SSAO-Meta", "X-SSAO-Near", "X-SSAO-Far", "X-SSAO-Mesh-Id"],
        )
    app.add_middleware(RequestContext, metrics=metrics)
    _publish_params_schema(app)
    return app


def _publish_params_schema(app: FastAPI) -> None:
    """params travels as a JSON string in a form field; put its schema in the document for clients and
    fuzzers (components/schemas/RenderParams)."""
    base = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            spec = base()
            schemas = spec.setdefault("components", {}).setdefault("schemas", {})
            params_schema = RenderParams.model_json_schema(ref_template="#/components/schemas/{model}")
            for name, sub in params_schema.pop("$defs", {}).items():
                schemas.setdefault(name, sub)
            schemas["RenderParams"] = params_schema
            _json_bodies(spec)
            app.openapi_schema = spec
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def _json_bodies(spec: dict[str, Any]) -> None:
    """Every form route with a `params` field also takes that object as an application/json body
    (service.api.forms: JSON_FIELD); the bakes route's is a BakeParams, the rest RenderParams."""
    schemas = spec["components"]["schemas"]
    for path, operations in spec["paths"].items():
        for op in operations.values():
            content = op.get("requestBody", {}).get("content", {})
            form = content.get("multipart/form-data", {}).get("schema", {}).get("$ref", "")
            fields = schemas.get(form.rsplit("/", 1)[-1], {}).get("properties", {})
            if JSON_FIELD in fields:
                model = "BakeParams" if path.startswith("/v1/bakes") else "RenderParams"
                content["application/json"] = {"schema": {"$ref": f"#/components/schemas/{model}"}}
