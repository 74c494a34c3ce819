"""Shared fixtures: an in-process GL pipeline, a TestClient over a real worker pool, scene helpers."""

from __future__ import annotations

import base64
import dataclasses
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from bench.harness.server import ServerProcess, free_port, processes  # noqa: F401  (re-exported for the tests)
from service.render import images
from service.render.job import MeshData, RenderJob, RenderResult
from service.scene import camera as cam
from service.scene.geometry import Geometry
from service.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
PROJECT_MESHES = ROOT / "meshes"  # shipped with the project (meshes/README.md: sources and licences)
MESHES = ROOT.parent / "shared" / "meshes"  # beside a developer's or CI's checkout; not in a user's clone


def project_mesh(name: str) -> Path:
    """A mesh shipped in meshes/: always there (a test using it never skips)."""
    path = PROJECT_MESHES / name
    if not path.is_file():
        pytest.fail(f"{path} is missing: it ships with the project (see meshes/README.md)")
    return path


def shared_mesh(name: str) -> Path:
    """A mesh of ../shared/meshes, for extra coverage only: the test skips, saying why, when the folder is not
    beside the checkout (a user's clone). What must always run uses project_mesh or generated meshes."""
    path = MESHES / name
    if not path.is_file():
        pytest.skip(f"extra coverage: {path} is absent (../shared/meshes is not beside this checkout)")
    return path


def pixels(served: dict[str, str | bytes]) -> dict[str, tuple]:
    """Each served image's decoded pixels (shape, dtype, bytes), from base64 text or raw bytes: what two renders
    of one view must share. Their PNG bytes need not match: ISA-L's deflate once gave the same rows of a
    16x12 depth image two streams (CI, 1 in ~1300 tests), both decoding to the same pixels."""
    out: dict[str, tuple] = {}
    for name, data in served.items():
        raw = base64.b64decode(data) if isinstance(data, str) else data
        if raw[:8] == b"\x89PNG\r\n\x1a\n":
            a = images.decode_png(raw)
            out[name] = (a.shape, a.dtype.str, a.tobytes())
        else:
            out[name] = (raw,)
    return out


def same_solid(a, b) -> bool:
    """Two service.scene.solid.Solid answers are the same: winding, faces and every per-piece array."""
    fields = ("bounds", "vertex_piece", "caps", "cap_piece")
    return (a.winding, a.faces) == (b.winding, b.faces) and all(
        np.array_equal(getattr(a, k), getattr(b, k)) for k in fields
    )


def torus_obj(offset: tuple[float, float, float] = (0.0, 0.0, 0.0), sections: int = 48) -> bytes:
    """A generated mesh as OBJ bytes: a torus (major radius 1, minor 0.35, lying in the xz plane) moved by
    ``offset``; 2 * sections^2 triangles."""
    import trimesh

    m = trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=sections, minor_sections=sections)
    m.apply_translation(offset)
    text = m.export(file_type="obj")
    return text.encode() if isinstance(text, str) else text


@pytest.fixture(scope="session")
def pipeline():
    from service.render.renderer import open_renderer

    with open_renderer() as p:
        yield p


def make_camera(
    geometry: Geometry,
    eye,
    target,
    up=(0.0, 1.0, 0.0),
    fov: float = 45.0,
    width: int = 128,
    height: int = 128,
    near: float | None = None,
    far: float | None = None,
) -> cam.Camera:
    pose = cam.look_at(eye, target, up)
    return cam.build_camera(
        pose,
        width,
        height,
        cam.intrinsics_from_fov(fov, width, height),
        geometry.vertices,
        geometry.faces,
        near,
        far,
    )


def render(
    pipeline,
    geometry: Geometry,
    camera: cam.Camera,
    method: str = "hemisphere",
    samples: int | None = None,
    radius: float = 0.5,
    blur: bool = True,
    outputs: tuple[str, ...] = ("ao", "normal", "depth"),
    normal_encoding: str = "camera",
    formats: dict[str, str] | None = None,
    hidden_faces: int = 0,
    **params: float,
) -> RenderResult:
    from service.render.methods import METHODS

    job = RenderJob(
        mesh_id=geometry.mesh_id,
        camera=camera,
        method=method,
        samples=samples or METHODS[method].default_samples,
        radius=radius,
        blur=blur,
        outputs=outputs,
        params=dict(params),
        mesh=MeshData.of(geometry, hidden_faces),
        normal_encoding=normal_encoding,
        formats=formats or {},
    )
    return pipeline.render(job)


def replace_job(job: RenderJob, **changes) -> RenderJob:
    return dataclasses.replace(job, **changes)


@pytest.fixture(scope="session")
def client() -> Iterator[TestClient]:
    from service.api.app import create_app

    app = create_app(Settings(_env_file=None, workers=2, queue_size=32))
    with TestClient(app) as c:
        yield c


def ao_float(result: RenderResult) -> np.ndarray:
    assert result.ao is not None
    return result.ao.astype(np.float64) / 255


# -- process inspection (fault and soak tests): /proc only, no extra dependencies --------------------------
def child_pids(pid: int) -> list[int]:
    """Direct children of ``pid`` (Linux /proc)."""
    return sorted(child for child, (parent, _) in processes().items() if parent == pid)


def render_worker_pids(server_pid: int) -> list[int]:
    """The render workers of a server: its spawned multiprocessing children (not the resource tracker)."""
    pids = []
    for pid in child_pids(server_pid):
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmdline:
            pids.append(pid)
    return pids


def rss_bytes(pid: int) -> int:
    """Resident memory of ``pid`` (VmRSS from /proc/PID/status)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError(f"no VmRSS for pid {pid}")
