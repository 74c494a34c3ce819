"""The render pipeline in this process, for scripts that want no server (``ssao-service render``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from service.api.schemas import RenderParams
from service.planning import Resolved, plan, view_meta
from service.render.cpu_methods import register_cpu_methods
from service.render.job import MeshData
from service.render.pipeline import Pipeline, create_context
from service.render.worker import render_payload
from service.scene.mesh import load_mesh
from service.scene.samples import DEFAULT_SAMPLE, get_sample
from service.settings import get_settings


def render_local(params: dict[str, Any], mesh_path: str | None = None) -> list[dict[str, Any]]:
    settings = get_settings()
    p = RenderParams.model_validate(params)
    if mesh_path:
        path = Path(mesh_path)
        g = load_mesh(path.read_bytes(), path.name, None, p.normals, p.crease_angle_deg, settings.max_triangles)
        resolved = Resolved(g, None, 0.0)
    else:
        sample = get_sample(p.sample or DEFAULT_SAMPLE)
        resolved = Resolved(sample.geometry, sample, 0.0)
    ctx = create_context()
    pipeline = Pipeline(ctx)
    register_cpu_methods(pipeline)
    jobs = plan(p, resolved, settings, renderer=pipeline.renderer)
    g = resolved.geometry
    mesh = MeshData(g.mesh_id, g.vertices, g.normals, g.faces)
    results = []
    try:
        for job in jobs:
            payload = render_payload(pipeline, dataclasses.replace(job, mesh=mesh))
            results.append({"images": payload["images"], "meta": view_meta(job, payload, resolved, pipeline.renderer)})
    finally:
        pipeline.release()
        ctx.release()
    return results
