"""Response schemas of the HTTP API (the request's are in service.request.params)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class Meta(BaseModel):
    model_config = ConfigDict(extra="allow")
    width: int
    height: int
    near: float
    far: float
    near_far_fitted: bool
    visible: bool
    radius: float
    method: str
    samples: int
    blur: bool
    note: str | None = Field(
        None,
        description='why the method is what it is (none named or "auto": the chart\'s choice and why; a radius '
        "wider than the screen-space methods see) and what a camera form could not carry over",
    )
    triangles: int
    mesh_id: str
    renderer: str
    formats: dict[str, str] = Field(default_factory=dict, description="the file format of each output")
    timings_ms: dict[str, float]


class RenderResponse(BaseModel):
    images: dict[str, str] = Field(
        description="base64 of each requested output's file: PNG by default; NPY or EXR as meta.formats says"
    )
    meta: Meta


class BatchResponse(BaseModel):
    results: list[RenderResponse]


class ErrorItem(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class ErrorResponse(BaseModel):
    detail: list[ErrorItem]


class Health(BaseModel):
    status: str


class Ready(BaseModel):
    status: str
    workers: int
    workers_alive: int
    busy: int
    queued: int
    renderer: str
    gl_version: str
