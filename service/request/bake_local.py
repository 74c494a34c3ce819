"""A bake without a server (``ssao-service bake MESH`` with no --url): the service's checks and files."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from service.render.bake_worker import BakeJob
from service.request.bakes import BakeParams, check_params, check_source


def bake_local(
    params: dict[str, Any],
    mesh_path: str,
    settings: Any,
    report: Callable[[str, float], None] | None = None,
) -> dict[str, Any]:
    """The whole bake in this process: the same checks, the same files as the service."""
    from pathlib import Path

    from service.render.bake import BakeOptions
    from service.render.bake_worker import BakeContext, run_bake
    from service.scene.bake_source import load_bake_source
    from service.scene.mesh import load_mesh
    from service.scene.views import default_radius

    p = BakeParams.model_validate(params)
    check_params(p, settings)
    path = Path(mesh_path)
    data = path.read_bytes()
    g = load_mesh(data, path.name, None, p.normals, p.crease_angle_deg, settings.max_triangles)
    source = load_bake_source(data, path.name, p.normals, p.crease_angle_deg)
    check_source(p, source, settings)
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
    state = BakeContext()
    try:
        return run_bake(BakeJob("local", source, options, uv=p.uv, bits=p.bits), state, report)
    finally:
        state.release()
