"""Scale-out for real, on loopback: two `ssao-service serve` processes behind Debian's nginx, configured with
the same upstream and proxy files as the compose nginx (deploy/nginx/ssao-upstream.conf, ssao-proxy.conf);
only the server list and the paths of this temporary nginx differ.

Checks: load spreads over both backends; one X-SSAO-Mesh-Id always reaches one backend (and an uploaded mesh
is found there, not on the other); a bake's status and files come from the backend holding it, whatever
the client's headers; a backend SIGKILLed mid-run costs no failed request (nginx retries on the survivor;
an answer it had begun to pass on when the backend died is cut off, and the client sends that one again,
as service.client does).
The figures (requests, spread, failures, p50) are printed; run with -s to see them.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest

from service.client import CUT

ROOT = Path(__file__).resolve().parents[2]
NGINX_DIR = ROOT / "deploy" / "nginx"
NGINX_SHARED = ("ssao-upstream.conf", "ssao-proxy.conf")
PARAMS = json.dumps({"width": 64, "height": 64})
_CUBE_VERTICES = [f"v {x} {y} {z}" for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
_CUBE_FACES = ["f 1 3 4 2", "f 5 6 8 7", "f 1 2 6 5", "f 3 7 8 4", "f 1 5 7 3", "f 2 4 8 6"]
CUBE_OBJ = "\n".join([*_CUBE_VERTICES, *_CUBE_FACES, ""]).encode()


def nginx_binary() -> str:
    found = shutil.which("nginx") or "/usr/sbin/nginx"
    if not Path(found).is_file():
        pytest.fail("nginx is missing: run scripts/bootstrap.sh --test (it apt-installs nginx-light)")
    return found


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def server_params() -> str:
    """The parameters of the committed server line (max_fails, fail_timeout), reused for loopback backends."""
    text = re.sub(r"#[^\n]*", "", (NGINX_DIR / "ssao-servers.conf").read_text())
    (line,) = [d.split() for d in text.split(";") if d.strip()]
    return " ".join(line[2:])


def write_nginx_conf(prefix: Path, listen: tuple[str, int], backends: list[tuple[str, int]]) -> Path:
    """A self-contained nginx prefix: the shared files verbatim, a loopback server list, paths inside prefix."""
    prefix.mkdir(parents=True, exist_ok=True)
    prefix.chmod(0o755)  # nginx workers drop root to nobody and must reach the temp paths
    for name in NGINX_SHARED:
        shutil.copyfile(NGINX_DIR / name, prefix / name)
    params = server_params()
    (prefix / "ssao-servers.conf").write_text("".join(f"server {h}:{p} {params};\n" for h, p in backends))
    temp = {}
    for kind in ("client_body", "proxy", "fastcgi", "uwsgi", "scgi"):
        d = prefix / "temp" / kind
        d.mkdir(parents=True, exist_ok=True)
        d.chmod(0o777)
        (prefix / "temp").chmod(0o755)
        temp[kind] = d
    conf = prefix / "nginx.conf"
    conf.write_text(
        f"""worker_processes 1;
error_log {prefix}/error.log notice;
pid {prefix}/nginx.pid;
events {{ worker_connections 256; }}
http {{
    include ssao-upstream.conf;
    access_log {prefix}/access.log ssao_upstream;
"""
        + "".join(f"    {kind}_temp_path {d};\n" for kind, d in temp.items())
        + f"""    server {{
        listen {listen[0]}:{listen[1]};
        include ssao-proxy.conf;
    }}
}}
"""
    )
    return conf


def test_nginx_config_parses() -> None:
    """The shared files parse in a real nginx (quick; the full run below is marked slow)."""
    prefix = Path(tempfile.mkdtemp(prefix="ssao-nginx-t-"))
    try:
        conf = write_nginx_conf(prefix, ("127.0.0.1", free_port()), [("127.0.0.1", 9), ("127.0.0.1", 10)])
        r = subprocess.run([nginx_binary(), "-p", str(prefix), "-c", str(conf), "-t", "-q"], capture_output=True)
        assert r.returncode == 0, r.stderr.decode()
    finally:
        shutil.rmtree(prefix, ignore_errors=True)


# ---- the live setup ----------------------------------------------------------------------------------------


class Proc:
    """A child in its own process group, so it is ended with everything it started (render workers)."""

    def __init__(self, name: str, cmd: list[str], env: dict[str, str], log: Path) -> None:
        self.name, self.log = name, log
        self._out = log.open("wb")
        self.p = subprocess.Popen(cmd, env=env, stdout=self._out, stderr=subprocess.STDOUT, start_new_session=True)

    def kill(self, sig: int = signal.SIGKILL) -> None:
        if self.p.poll() is None:
            os.killpg(self.p.pid, sig)
        self.p.wait(timeout=15)

    def stop(self) -> None:
        if self.p.poll() is None:
            try:
                os.killpg(self.p.pid, signal.SIGTERM)
                self.p.wait(timeout=15)
            except (subprocess.TimeoutExpired, ProcessLookupError):
                pass
        with contextlib.suppress(ProcessLookupError):  # what is left of the group (a worker outliving its server)
            os.killpg(self.p.pid, signal.SIGKILL)
        self.p.wait(timeout=15)
        self._out.close()

    def tail(self, n: int = 3000) -> str:
        self._out.flush()
        return self.log.read_bytes()[-n:].decode(errors="replace")


@dataclass
class Cluster:
    url: str
    backends: dict[str, Proc]  # "127.0.0.1:port" -> server
    nginx: Proc
    prefix: Path


def wait_for(url: str, what: str, procs: list[Proc], timeout: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout
    last = ""
    while time.monotonic() < deadline:
        for p in procs:
            if p.p.poll() is not None:
                pytest.fail(f"{p.name} exited ({p.p.returncode}) before {what}:\n{p.tail()}")
        try:
            r = httpx.get(url, timeout=2)
            if r.status_code == 200:
                return r.json() if "json" in r.headers.get("content-type", "") else {}
            last = f"{r.status_code} {r.text[:200]}"
        except httpx.HTTPError as exc:
            last = repr(exc)
        time.sleep(0.2)
    pytest.fail(f"{what}: no 200 from {url} in {timeout:.0f} s (last: {last})\n" + procs[0].tail())


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    server = Path(sys.executable).parent / "ssao-service"
    if not server.is_file():
        pytest.fail(f"{server} missing: pip install -e . (scripts/bootstrap.sh --test)")
    nginx = nginx_binary()
    prefix = Path(tempfile.mkdtemp(prefix="ssao-scaleout-"))
    procs: list[Proc] = []
    try:
        backends: dict[str, Proc] = {}
        base = {k: v for k, v in os.environ.items() if not k.startswith("SSAO_")}
        for i in range(2):
            port = free_port()
            env = {**base, "SSAO_HOST": "127.0.0.1", "SSAO_PORT": str(port), "SSAO_WORKERS": "1",
                   "SSAO_LP_NUM_THREADS": "1", "SSAO_LOG_JSON": "false"}  # fmt: skip
            p = Proc(f"backend{i}", [str(server), "serve"], env, prefix / f"backend{i}.log")
            procs.append(p)
            backends[f"127.0.0.1:{port}"] = p
        for addr, p in backends.items():
            ready = wait_for(f"http://{addr}/readyz", f"{p.name} ready", [p])
            print(f"\n{p.name} {addr} ready: renderer={ready.get('renderer')!r}")
        listen = ("127.0.0.1", free_port())
        hosts = [(a.split(":")[0], int(a.split(":")[1])) for a in backends]
        conf = write_nginx_conf(prefix, listen, hosts)
        ng = Proc("nginx", [nginx, "-p", str(prefix), "-c", str(conf), "-g", "daemon off;"], base, prefix / "nginx.out")
        procs.append(ng)
        url = f"http://{listen[0]}:{listen[1]}"
        wait_for(f"{url}/nginx-healthz", "nginx up", [ng])
        yield Cluster(url, backends, ng, prefix)
    finally:
        for p in reversed(procs):
            p.stop()
        shutil.rmtree(prefix, ignore_errors=True)


@dataclass
class Result:
    key: str | None
    status: int
    upstream: str  # the backend that answered: the last address nginx tried
    tried: int
    seconds: float
    body: str
    cut: bool = False  # the first answer was cut off mid-body and the client sent it again


def render(client: httpx.Client, url: str, mesh_key: str | None = None, params: str = PARAMS) -> Result:
    headers = {"X-SSAO-Mesh-Id": mesh_key} if mesh_key else {}
    t0 = time.perf_counter()
    cut = False
    try:
        r = client.post(f"{url}/v1/render", files={"params": (None, params)}, headers=headers)
    except CUT:
        # A backend killed after its answer had begun (nginx had passed its headers on, so it cannot hand the
        # request to the other replica): the client sends it again, as service.client does.
        cut = True
        r = client.post(f"{url}/v1/render", files={"params": (None, params)}, headers=headers)
    dt = time.perf_counter() - t0
    tried = [a.strip() for a in r.headers.get("x-upstream", "").split(",") if a.strip()]
    if r.status_code == 200:
        assert set(r.json()["images"]) >= {"ao", "normal", "depth"}
    return Result(mesh_key, r.status_code, tried[-1] if tried else "", len(tried), dt, r.text[:300], cut)


def load(url: str, n: int, threads: int, keys: list[str | None] | None = None, on_each=None) -> list[Result]:
    results: list[Result] = []
    lock = threading.Lock()
    local = threading.local()

    def one(i: int) -> None:
        if not hasattr(local, "client"):
            local.client = httpx.Client(timeout=90)
        r = render(local.client, url, keys[i % len(keys)] if keys else None)
        with lock:
            results.append(r)
            if on_each:
                on_each(len(results))

    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(one, range(n)))
    return results


def report(title: str, results: list[Result]) -> None:
    ok = sum(r.status == 200 for r in results)
    spread = dict(sorted(Counter(r.upstream for r in results).items()))
    lat = sorted(r.seconds for r in results)
    p50 = statistics.median(lat) * 1000
    p95 = lat[min(len(lat) - 1, int(0.95 * len(lat)))] * 1000
    retried = sum(r.tried > 1 for r in results)
    print(
        f"{title}: requests={len(results)} ok={ok} failures={len(results) - ok} retried_by_nginx={retried} "
        f"cut_and_resent={sum(r.cut for r in results)} spread={spread} p50={p50:.1f} ms p95={p95:.1f} ms"
    )


def _upstream(r: httpx.Response) -> str:
    return r.headers.get("x-upstream", "").split(",")[-1].strip()


def bake_round_trips(url: str, mesh_key: str | None, other_keys: list[str]) -> str:
    """Submit a small bake of the cube through nginx, follow it to the end and download its files, with no
    routing header and with headers that would send a render elsewhere; every answer must come from the
    replica that accepted the bake. Returns that replica."""
    headers = {"X-SSAO-Mesh-Id": mesh_key} if mesh_key else {}
    params = json.dumps({"texture_size": 64, "samples": 16, "margin_px": 2})
    with httpx.Client(timeout=90) as c:
        r = c.post(
            f"{url}/v1/bakes",
            files={"mesh": ("cube.obj", CUBE_OBJ, "text/plain")},
            data={"params": params},
            headers=headers,
        )
        assert r.status_code == 202, r.text
        home = _upstream(r)
        status_url = url + r.json()["status_url"]
        deadline = time.monotonic() + 120
        seen = set()
        while True:
            for k in [None, *other_keys[:4]]:  # none, then keys owned by either backend
                s = c.get(status_url, headers={"X-SSAO-Mesh-Id": k} if k else {})
                assert s.status_code == 200, s.text
                seen.add(_upstream(s))
            body = s.json()
            if body["status"] in ("done", "failed", "cancelled"):
                break
            assert time.monotonic() < deadline, f"bake still {body['status']} after 120 s"
            time.sleep(0.3)
        assert body["status"] == "done", body
        assert seen == {home}, f"status of a bake held by {home} came from {seen}"
        for name, path in body["result"].items():
            f = c.get(url + path, headers={"X-SSAO-Mesh-Id": other_keys[-1]})
            assert (f.status_code, _upstream(f)) == (200, home), (name, f.status_code, f.text[:200])
        ao = np.load(io.BytesIO(c.get(url + body["result"]["vertex_ao.npy"]).content))
        # CUBE_OBJ is wound inward: each corner sees the inside of a cube's corner, a quarter of its hemisphere
        assert ao.shape == (8,) and np.all(np.abs(ao - 0.25) < 0.1), ao
    return home


@pytest.mark.slow
def test_scale_out_behind_nginx(cluster: Cluster) -> None:
    url, addrs = cluster.url, sorted(cluster.backends)

    # 1. Load without a mesh key spreads over both backends (the key is then nginx's random request id).
    t0 = time.perf_counter()
    spread = load(url, 40, 4)
    report(f"spread ({time.perf_counter() - t0:.1f} s, 4 threads)", spread)
    assert all(r.status == 200 for r in spread), [r.body for r in spread if r.status != 200][:3]
    counts = Counter(r.upstream for r in spread)
    assert set(counts) == set(addrs), f"one backend got everything: {counts}"

    # 2. Consistent hashing: every request with one X-SSAO-Mesh-Id reaches the same backend. 32 keys, so
    # both backends own some whatever the (random-port-dependent) hash ring looks like.
    keys = [f"mesh-{i}" for i in range(32)]
    hashed = load(url, 64, 4, keys=keys)
    report("32 keys x 2", hashed)
    assert all(r.status == 200 for r in hashed), [r.body for r in hashed if r.status != 200][:3]
    owner: dict[str, set[str]] = {}
    for r in hashed:
        owner.setdefault(r.key or "", set()).add(r.upstream)
    assert all(len(v) == 1 for v in owner.values()), {k: v for k, v in owner.items() if len(v) > 1}
    by_backend = {a: sorted(k for k, v in owner.items() if a in v) for a in addrs}
    print("keys per backend:", {a: len(ks) for a, ks in by_backend.items()})
    assert all(by_backend.values()), f"32 keys all hashed to one backend: {by_backend}"

    # 3. An uploaded mesh is cached where its key hashes, so renders naming it with that key find it.
    with httpx.Client(timeout=90) as c:
        key = keys[0]
        up = c.post(
            f"{url}/v1/meshes", files={"mesh": ("cube.obj", CUBE_OBJ, "text/plain")}, headers={"X-SSAO-Mesh-Id": key}
        )
        assert up.status_code == 201, up.text
        mesh_id = up.json()["mesh_id"]
        home = up.headers["x-upstream"].split(",")[-1].strip()
        camera = {"eye": [3.0, 2.0, 4.0], "target": [0.0, 0.0, 0.0]}
        params = json.dumps({"width": 64, "height": 64, "mesh_id": mesh_id, "camera": camera})
        hit = [render(c, url, key, params) for _ in range(3)]
        assert [(r.status, r.upstream) for r in hit] == [(200, home)] * 3, [r.body for r in hit]
        other = next(k for a, ks in by_backend.items() if a != home for k in ks)
        miss = render(c, url, other, params)
        assert (miss.status, miss.upstream) == (404, next(a for a in addrs if a != home)), miss.body
        print(f"mesh {mesh_id[:12]} uploaded with key {key!r}: 3/3 renders hit {home}; another key -> 404")

    # 3b. Bakes are jobs on the replica that took the POST; the id carries the key nginx hashed the POST on,
    # so status and files come from that replica whatever header (or none) the later requests carry.
    bake_homes = bake_round_trips(url, mesh_key=None, other_keys=keys)
    keyed = [bake_round_trips(url, mesh_key=ks[0], other_keys=keys) for ks in by_backend.values()]
    assert sorted(keyed) == addrs, f"bakes keyed to each backend did not land on both: {keyed}"
    with httpx.Client(timeout=90) as c:  # by mesh id, with the upload's key: the replica holding the mesh
        params = json.dumps({"mesh_id": mesh_id, "outputs": ["vertex"], "samples": 16})
        r = c.post(f"{url}/v1/bakes", files={"params": (None, params)}, headers={"X-SSAO-Mesh-Id": key})
        assert r.status_code == 202, r.text
        assert r.headers["x-upstream"].split(",")[-1].strip() == home
    print(f"bakes: unkeyed one held by {bake_homes}, keyed ones by {keyed}; every status and file from its holder")

    # 4. SIGKILL one backend mid-run: nginx retries what it had sent there, so no request fails.
    victim_addr = addrs[0]
    killed_at: list[float] = []

    def maybe_kill(done: int) -> None:
        if done == 12 and not killed_at:
            cluster.backends[victim_addr].kill(signal.SIGKILL)
            killed_at.append(time.perf_counter())

    t0 = time.perf_counter()
    during = load(url, 40, 4, on_each=maybe_kill)
    report(f"kill {victim_addr} after 12 of 40 ({time.perf_counter() - t0:.1f} s)", during)
    assert killed_at, "the backend was never killed"
    failed = [r for r in during if r.status != 200]
    assert not failed, f"{len(failed)} requests failed: {[(r.status, r.body) for r in failed[:3]]}"
    # Only an answer under way at the kill can be cut (rare: the kill must land between the backend's header
    # and body writes; seen once, in a CI run under load), at most one per client thread.
    assert sum(r.cut for r in during) <= 4
    survivor = addrs[1]
    tail = during[-16:]  # well after the kill: only the survivor answers
    assert all(r.upstream == survivor for r in tail), Counter(r.upstream for r in tail)

    # The survivor carries on, keyed requests of the dead backend's keys included.
    after = load(url, 16, 4, keys=keys)
    report("after the kill", after)
    assert all(r.status == 200 and r.upstream == survivor for r in after)
    errors = (cluster.prefix / "error.log").read_text(errors="replace")
    print("nginx upstream errors logged:", len(re.findall(r"upstream", errors)))
