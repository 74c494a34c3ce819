"""A small Python client, so scripts need no hand-written HTTP: params go as a JSON body, or as a multipart
form when a mesh file goes with them.

    from service.client import Client
    with Client("http://127.0.0.1:8000") as c:
        mesh_id = c.upload("bunny.obj")
        views = c.render_many({"orbit": {"n": 24}, "width": 512}, mesh_id=mesh_id, progress=True)
        views[0]["images"]["ao"]        # PNG bytes
        # every camera form and output format of the API passes through as it is:
        views = c.render_many({"transforms": json.load(open("transforms.json")), "outputs": ["depth"],
                               "formats": {"depth": "npy"}}, mesh_id=mesh_id)
        depth = decode_output(views[0], "depth")   # (H, W) float32
        bake = c.bake({"texture_size": 1024}, mesh="bunny.obj", progress=True)
        bake["files"]["texture.png"]    # also vertex_ao.npy, mesh.glb, mesh.ply

A render that names an unknown mesh id (another replica, or evicted) is retried once after re-uploading the
mesh, when the client knows where it came from. A render whose response is cut off (the connection closed
mid-body: a replica killed after its answer had begun, which a proxy cannot hand to another replica) is sent
once more; renders are pure functions of the request.
"""

from __future__ import annotations

import base64
import hashlib
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

MeshSource = str | Path | bytes | None
BATCH_CHUNK = 8  # views per request in render_many: big enough to fill the pool, small enough for progress


def decode_output(result: dict[str, Any], name: str) -> Any:
    """An output of a decoded result as an array, by its format in ``meta["formats"]``: PNG -> uint8 / uint16
    array, NPY -> float32 array, EXR -> {channel: float32 array}."""
    from service.render.images import decode

    fmt = result["meta"].get("formats", {}).get(name, "png8")
    return decode(result["images"][name], fmt)


class ServiceError(RuntimeError):
    def __init__(self, status: int, detail: Any) -> None:
        self.status, self.detail = status, detail
        msg = detail[0].get("msg") if isinstance(detail, list) and detail and isinstance(detail[0], dict) else detail
        super().__init__(f"HTTP {status}: {msg}")


# What httpx raises when the connection closes before the response is whole.
CUT = (httpx.RemoteProtocolError, httpx.ReadError)


def _once_more_if_cut(send: Callable[[], httpx.Response]) -> httpx.Response:
    """``send()``, and once more if its response was cut off (CUT)."""
    try:
        return send()
    except CUT:
        return send()


def _file(mesh: MeshSource, name: str | None = None) -> tuple[str, bytes]:
    if isinstance(mesh, bytes):
        return name or "mesh", mesh
    path = Path(str(mesh))
    return path.name, path.read_bytes()


class Client:
    def __init__(
        self,
        url: str = "http://127.0.0.1:8000",
        api_key: str | None = None,
        timeout: float = 300,
        http: httpx.Client | None = None,
    ) -> None:
        headers = {"X-API-Key": api_key} if api_key else {}
        # `http` lets tests pass FastAPI's TestClient (an httpx.Client) instead of a network client.
        self.http = http or httpx.Client(base_url=url.rstrip("/"), headers=headers, timeout=timeout)
        self._sources: dict[str, tuple[tuple[str, bytes], dict[str, Any]]] = {}
        self._route: dict[str, str] = {}  # mesh id -> load-balancer key

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.http.close()

    @staticmethod
    def _check(r: httpx.Response) -> httpx.Response:
        if r.status_code >= 400:
            try:
                detail = r.json().get("detail")
            except ValueError:
                detail = r.text
            raise ServiceError(r.status_code, detail)
        return r

    # -- meshes ---------------------------------------------------------------------------------------
    def upload(
        self, mesh: MeshSource, name: str | None = None, normals: str = "auto", crease_angle_deg: float = 30.0
    ) -> str:
        f = _file(mesh, name)
        form = {"normals": normals, "crease_angle_deg": str(crease_angle_deg)}
        # Behind a load balancer hashing on X-SSAO-Mesh-Id, the upload and every later request about this
        # mesh must carry the same key; the server's id is not known before the upload, so use the bytes'.
        key = hashlib.sha256(f[1]).hexdigest()
        r = self.http.post("/v1/meshes", files={"mesh": f}, data=form, headers={"X-SSAO-Mesh-Id": key})
        info = self._check(r).json()
        self._sources[info["mesh_id"]] = (f, form)
        self._route[info["mesh_id"]] = key
        return info["mesh_id"]

    def _key(self, mesh_id: str) -> dict[str, str]:
        return {"X-SSAO-Mesh-Id": self._route.get(mesh_id, mesh_id)}

    def mesh_info(self, mesh_id: str) -> dict[str, Any]:
        return self._check(self.http.get(f"/v1/meshes/{mesh_id}", headers=self._key(mesh_id))).json()

    def delete(self, mesh_id: str) -> None:
        self._check(self.http.delete(f"/v1/meshes/{mesh_id}", headers=self._key(mesh_id)))

    # -- renders --------------------------------------------------------------------------------------
    def _post_params(
        self, route: str, p: dict[str, Any], files: dict[str, Any] | None, headers: dict[str, str]
    ) -> httpx.Response:
        """params as a JSON body when there is no file to send (the server parses it without a form:
        0.2-0.8 ms less of its CPU a cached 512² render, 4 rounds of 300), else as the form's text field."""
        if files is None:
            return self.http.post(route, content=json.dumps(p), headers={**headers, "Content-Type": "application/json"})
        return self.http.post(route, data={"params": json.dumps(p)}, files=files, headers=headers)

    def _post_render(self, params: dict[str, Any], mesh: MeshSource, mesh_id: str | None) -> dict[str, Any]:
        p = dict(params)
        headers = {}
        files = None
        if mesh_id is not None:
            p["mesh_id"] = mesh_id
            headers.update(self._key(mesh_id))  # lets a load balancer keep a mesh on one replica
        elif mesh is not None:
            files = {"mesh": _file(mesh)}
        r = _once_more_if_cut(lambda: self._post_params("/v1/render", p, files, headers))
        if r.status_code == 404 and mesh_id in self._sources:
            f, form = self._sources[mesh_id]
            self._check(self.http.post("/v1/meshes", files={"mesh": f}, data=form, headers=headers))
            r = _once_more_if_cut(lambda: self._post_params("/v1/render", p, None, headers))
        body = self._check(r).json()
        return body

    @staticmethod
    def _decode(result: dict[str, Any]) -> dict[str, Any]:
        return {
            "images": {k: base64.b64decode(v) for k, v in result["images"].items()},
            "meta": result["meta"],
        }

    def render(
        self, params: dict[str, Any] | None = None, mesh: MeshSource = None, mesh_id: str | None = None
    ) -> dict[str, Any]:
        """One view: {"images": {name: PNG bytes}, "meta": {...}}."""
        body = self._post_render(params or {}, mesh, mesh_id)
        if "results" in body:
            raise ValueError("params describe a batch; use render_many")
        return self._decode(body)

    def render_many(
        self,
        params: dict[str, Any],
        mesh: MeshSource = None,
        mesh_id: str | None = None,
        progress: bool = False,
    ) -> list[dict[str, Any]]:
        """Every view of `cameras` or `orbit` (or one view), in order. A mesh file is uploaded once."""
        p = dict(params)
        if mesh is not None and mesh_id is None and (p.get("cameras") or p.get("orbit") or p.get("transforms")):
            mesh_id = self.upload(mesh)
            mesh = None
        if p.get("orbit"):
            # Sent as slices of the same orbit (`first`, `count`), so a long one shows progress.
            orbit = dict(p.pop("orbit"))
            n = int(orbit.get("n", 24))
            total = n
            chunks = [
                {"orbit": {**orbit, "first": i, "count": min(BATCH_CHUNK, n - i)}} for i in range(0, n, BATCH_CHUNK)
            ]
        elif p.get("cameras"):
            cameras = p.pop("cameras")
            total = len(cameras)
            chunks = [{"cameras": cameras[i : i + BATCH_CHUNK]} for i in range(0, total, BATCH_CHUNK)]
        elif p.get("transforms"):
            # Slices of the file's frames, with everything else of the file kept in each.
            transforms = dict(p.pop("transforms"))
            frames = list(transforms.pop("frames", []))
            total = len(frames)
            chunks = [
                {"transforms": {**transforms, "frames": frames[i : i + BATCH_CHUNK]}}
                for i in range(0, max(total, 1), BATCH_CHUNK)
            ]
        else:
            return [self.render(p, mesh, mesh_id)]
        bar = None
        if progress and total > BATCH_CHUNK:
            from tqdm import tqdm

            bar = tqdm(total=total, unit="view")
        out: list[dict[str, Any]] = []
        try:
            for chunk in chunks:
                body = self._post_render({**p, **chunk}, mesh, mesh_id)
                results = [self._decode(r) for r in body.get("results", [body])]
                for r in results:
                    if isinstance(r["meta"].get("frame"), dict):  # the frame's index in the whole file
                        r["meta"]["frame"]["index"] += len(out)
                out.extend(results)
                if bar is not None:
                    bar.update(len(results))
        finally:
            if bar is not None:
                bar.close()
        return out

    # -- bakes ----------------------------------------------------------------------------------------
    def submit_bake(
        self,
        params: dict[str, Any] | None = None,
        mesh: MeshSource = None,
        mesh_id: str | None = None,
        retries: int = 5,
    ) -> str:
        """Queue a bake (POST /v1/bakes); returns its id. A full bake queue (429) is retried after its
        Retry-After, up to ``retries`` times."""
        import time

        p = dict(params or {})
        files = None
        headers: dict[str, str] = {}
        if mesh_id is not None:
            p["mesh_id"] = mesh_id
            headers.update(self._key(mesh_id))
        elif mesh is not None:
            f = _file(mesh)
            files = {"mesh": f}
            # The routing key the bake id will carry (a load balancer sends its status requests by it).
            headers["X-SSAO-Mesh-Id"] = hashlib.sha256(f[1]).hexdigest()
        for attempt in range(retries + 1):
            r = self._post_params("/v1/bakes", p, files, headers)
            if r.status_code == 404 and mesh_id in self._sources and attempt == 0:
                src, form = self._sources[mesh_id]
                self._check(self.http.post("/v1/meshes", files={"mesh": src}, data=form, headers=headers))
                continue
            if r.status_code == 429 and attempt < retries:
                time.sleep(float(r.headers.get("Retry-After", "2")))
                continue
            return self._check(r).json()["bake_id"]
        raise ServiceError(429, "the bake queue stayed full")

    @staticmethod
    def _bake_key(bake_id: str) -> dict[str, str]:
        # A bake id ends in the routing key of its POST. deploy/nginx reads it from the path; a balancer that
        # hashes only on the header (an ingress, say) gets it here, so it too reaches the replica holding the job.
        return {"X-SSAO-Mesh-Id": bake_id.split("-", 1)[-1]}

    def bake_status(self, bake_id: str) -> dict[str, Any]:
        return self._check(self.http.get(f"/v1/bakes/{bake_id}", headers=self._bake_key(bake_id))).json()

    def cancel_bake(self, bake_id: str) -> None:
        """Cancel a queued or running bake, or forget a finished one."""
        self._check(self.http.delete(f"/v1/bakes/{bake_id}", headers=self._bake_key(bake_id)))

    def bake_file(self, bake_id: str, name: str) -> bytes:
        return self._check(self.http.get(f"/v1/bakes/{bake_id}/{name}", headers=self._bake_key(bake_id))).content

    def wait_bake(self, bake_id: str, progress: bool = False, poll_s: float = 0.5) -> dict[str, Any]:
        """Poll until the bake finishes; a tqdm bar follows its progress. Ctrl-C cancels the bake."""
        import time

        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=100, unit="%", bar_format="{l_bar}{bar}| {n:.0f}/100 [{elapsed}<{remaining}{postfix}]")
        try:
            while True:
                status = self.bake_status(bake_id)
                if bar is not None:
                    bar.n = round(100 * status["progress"], 1)
                    bar.set_postfix_str(status["stage"], refresh=False)
                    bar.refresh()
                if status["status"] in ("done", "failed", "cancelled"):
                    return status
                time.sleep(poll_s)
        except KeyboardInterrupt:
            self.cancel_bake(bake_id)
            raise
        finally:
            if bar is not None:
                bar.close()

    def bake(
        self,
        params: dict[str, Any] | None = None,
        mesh: MeshSource = None,
        mesh_id: str | None = None,
        progress: bool = False,
    ) -> dict[str, Any]:
        """Submit, follow and download: {"status": {...}, "files": {name: bytes}}. Raises ServiceError when
        the bake fails or is cancelled."""
        bake_id = self.submit_bake(params, mesh, mesh_id)
        status = self.wait_bake(bake_id, progress=progress)
        if status["status"] != "done":
            raise ServiceError(500 if status["status"] == "failed" else 410, status.get("error") or status["status"])
        files = {name: self.bake_file(bake_id, name) for name in status["result"]}
        return {"status": status, "files": files}
