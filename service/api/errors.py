"""Errors a client can act on, in one JSON shape: {"detail": [{"loc": [...], "msg": "...", "type": "..."}]}.

FastAPI's own 422s have that shape already; ours match it so clients parse one format."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.render.pool import JobTimeout, PoolError, RenderFailed


class ApiError(Exception):
    def __init__(
        self,
        status: int,
        loc: list[str | int],
        msg: str,
        type_: str = "value_error",
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(msg)
        self.status, self.loc, self.msg, self.type, self.headers = status, loc, msg, type_, headers


def error_body(loc: list[str | int], msg: str, type_: str) -> dict[str, Any]:
    return {"detail": [{"loc": loc, "msg": msg, "type": type_}]}


def params_validation_error(exc: ValidationError, prefix: list[str | int]) -> ApiError:
    """A pydantic error in the params JSON, as one 422 naming the first bad field (all are listed)."""
    items = [
        {"loc": [*prefix, *e["loc"]], "msg": e["msg"], "type": e["type"]}
        for e in exc.errors(include_url=False, include_context=False, include_input=False)
    ]
    err = ApiError(422, items[0]["loc"], "; ".join(f"{'.'.join(map(str, i['loc']))}: {i['msg']}" for i in items))
    err.items = items  # type: ignore[attr-defined]
    return err


def install(app: FastAPI) -> None:
    @app.exception_handler(ApiError)
    async def _api_error(request: Request, exc: ApiError) -> JSONResponse:
        items = getattr(exc, "items", None) or [{"loc": exc.loc, "msg": exc.msg, "type": exc.type}]
        return JSONResponse({"detail": items}, status_code=exc.status, headers=exc.headers)

    @app.exception_handler(PoolError)
    async def _pool_error(request: Request, exc: PoolError) -> JSONResponse:
        headers = {} if isinstance(exc, JobTimeout) else {"Retry-After": "1"}
        return JSONResponse(error_body(["pool"], str(exc), type(exc).__name__), status_code=exc.status, headers=headers)

    @app.exception_handler(RenderFailed)
    async def _render_failed(request: Request, exc: RenderFailed) -> JSONResponse:
        return JSONResponse(error_body(["render"], str(exc).splitlines()[0], "render_failed"), status_code=500)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        # Starlette's own 400s (broken multipart), 404s and 405s, in the one error shape.
        loc: list[str | int] = ["body"] if exc.status_code == 400 else ["path"]
        return JSONResponse(
            error_body(loc, str(exc.detail), "http_error"), status_code=exc.status_code, headers=exc.headers
        )

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        items = [
            {"loc": list(e.get("loc", [])), "msg": e.get("msg", ""), "type": e.get("type", "value_error")}
            for e in exc.errors()
        ]
        return JSONResponse({"detail": items}, status_code=422)
