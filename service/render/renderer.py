"""The one way to get a renderer: a headless EGL context, a Pipeline on it, and the CPU methods (Embree)
registered. Used by the worker processes, the in-process CLI path, tests and benchmarks alike."""

from __future__ import annotations

from service.render import draw_order
from service.render.cpu_methods import register_cpu_methods
from service.render.pipeline import PACKED, GBufferFormat, Pipeline, create_context
from service.scene import normals


def open_renderer(mesh_cache_size: int = 8, gbuffer_format: GBufferFormat = PACKED) -> Pipeline:
    """A ready pipeline that owns its context: ``release()`` (or leaving ``with``) frees both."""
    ctx = create_context()
    try:
        pipeline = Pipeline(ctx, mesh_cache_size=mesh_cache_size, gbuffer_format=gbuffer_format)
    except Exception:
        ctx.release()
        raise
    pipeline.owns_context = True
    register_cpu_methods(pipeline)
    # what a mesh's upload and its levels of detail run compiled, compiled now rather than in a request
    draw_order.warm_up()
    normals.warm_up()
    return pipeline
