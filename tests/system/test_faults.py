"""Faults: a worker killed mid-job, a job past its deadline, a full queue, a client that goes away, a
graceful shutdown with a render in flight, and a host where no GL context can be made.

Each is provoked for real (SIGKILL, a render too heavy for the deadline, concurrent clients, SIGTERM, an
EGL loader pointed at nothing) and the answer is pinned: its status, its message, how fast it comes, and
that the pool is whole again afterwards.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi.testclient import TestClient

from service.api.app import create_app
from service.settings import Settings
from tests.conftest import ServerProcess, child_pids, render_worker_pids

pytestmark = pytest.mark.slow

# ~1.3 s on 2 cores of llvmpipe; long enough to act on mid-render, short enough to run several times.
# A GL method by name: these tests are about the pool, and a default on the CPU tracer (rtao) would keep
# both cores busy beside the server process.
HEAVY = {"width": 1024, "height": 1024, "samples": 128, "method": "hemisphere"}
SMALL = {"width": 48, "height": 48}


def wait_until(pred: Callable[[], Any], timeout: float = 30.0, what: str = "condition") -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        time.sleep(0.01)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


class Call(threading.Thread):
    """One request in a thread, with when it was sent and answered (monotonic seconds)."""

    def __init__(self, send: Callable[[], Any]) -> None:
        super().__init__(daemon=True)
        self.send = send
        self.response: Any = None
        self.error: BaseException | None = None
        self.started_at = self.done_at = 0.0

    def run(self) -> None:
        self.started_at = time.monotonic()
        try:
            self.response = self.send()
        except BaseException as exc:
            self.error = exc
        self.done_at = time.monotonic()

    @property
    def elapsed(self) -> float:
        return self.done_at - self.started_at

    def result(self, timeout: float = 60.0) -> Any:
        self.join(timeout)
        assert not self.is_alive(), f"the request hung for more than {timeout:g} s"
        if self.error is not None:
            raise self.error
        return self.response


def _params(p: dict) -> dict[str, str]:
    return {"params": json.dumps(p)}


def _error(r) -> dict:
    detail = r.json()["detail"]
    assert isinstance(detail, list) and detail, r.text
    return detail[0]


# -- in-process app, 1 worker, queue of 1 -----------------------------------------------------------------
@pytest.fixture(scope="module")
def solo() -> Iterator[TestClient]:
    app = create_app(Settings(_env_file=None, workers=1, queue_size=1))
    with TestClient(app) as c:
        yield c


def _pid(client: TestClient, i: int = 0) -> int | None:
    proc = client.app.state.pool.workers[i].process
    return proc.pid if proc is not None and proc.is_alive() else None


def _assert_whole(client: TestClient) -> dict:
    # A worker abandoned at a deadline is replaced just after the 504 goes out: give it that moment.
    wait_until(lambda: client.get("/readyz").json()["busy"] == 0, what="the pool to settle")
    r = client.get("/readyz")
    body = r.json()
    assert r.status_code == 200 and body["workers_alive"] == body["workers"], body
    assert body["busy"] == 0 and body["queued"] == 0, body
    return body


def _busy(client: TestClient) -> bool:
    return client.get("/readyz").json()["busy"] >= 1


def test_worker_killed_mid_job_is_replaced_and_the_job_retried(solo) -> None:
    pool = solo.app.state.pool
    pid0, restarts0 = _pid(solo), pool.restarts
    assert pid0 is not None
    call = Call(lambda: solo.post("/v1/render", data=_params(HEAVY)))
    call.start()
    wait_until(lambda: _busy(solo), what="the heavy render to start")
    time.sleep(0.2)
    os.kill(pid0, signal.SIGKILL)
    r = call.result(timeout=60)
    # The pool retries a job once on a fresh worker when its worker dies: the client sees a normal 200.
    assert r.status_code == 200, r.text[:300]
    assert r.json()["meta"]["width"] == HEAVY["width"]
    assert pool.restarts == restarts0 + 1
    pid1 = _pid(solo)
    assert pid1 is not None and pid1 != pid0
    _assert_whole(solo)
    assert solo.post("/v1/render", data=_params(SMALL)).status_code == 200


def test_worker_killed_twice_in_one_job_is_a_503_not_a_500(solo) -> None:
    pool = solo.app.state.pool
    pid0, restarts0 = _pid(solo), pool.restarts
    call = Call(lambda: solo.post("/v1/render", data=_params(HEAVY)))
    call.start()
    wait_until(lambda: _busy(solo), what="the heavy render to start")
    time.sleep(0.2)
    os.kill(pid0, signal.SIGKILL)
    # The retry runs on the replacement as soon as it is ready (its `info` is set from its "ready"
    # message); kill that one too, mid-render.
    worker = pool.workers[0]
    pid1 = wait_until(lambda: (p := worker.info.get("pid")) not in (None, pid0) and p, what="the replacement")
    wait_until(lambda: _busy(solo), what="the retry to start")
    time.sleep(0.3)
    os.kill(pid1, signal.SIGKILL)
    r = call.result(timeout=60)
    assert r.status_code == 503, r.text[:300]
    err = _error(r)
    assert err["loc"] == ["pool"] and "died" in err["msg"] and "retried once" in err["msg"], err
    assert r.headers.get("retry-after") == "1"
    assert pool.restarts == restarts0 + 2
    pid2 = _pid(solo)
    assert pid2 not in (None, pid0, pid1)
    _assert_whole(solo)
    assert solo.post("/v1/render", data=_params(SMALL)).status_code == 200


def test_queue_full_is_a_fast_503_with_retry_after(solo) -> None:
    _assert_whole(solo)
    barrier = threading.Barrier(3)

    def send():
        barrier.wait()
        return solo.post("/v1/render", data=_params(HEAVY))

    calls = [Call(send) for _ in range(3)]
    for c in calls:
        c.start()
    responses = [c.result(timeout=60) for c in calls]
    by_status = sorted(zip((r.status_code for r in responses), calls, responses, strict=True), key=lambda t: t[0])
    assert [s for s, _, _ in by_status] == [200, 200, 503], [r.text[:200] for r in responses]
    (_, first, _), (_, second, _), (_, refused, r503) = by_status
    assert r503.headers.get("retry-after") == "1"
    err = _error(r503)
    assert err["loc"] == ["pool"] and "busy" in err["msg"] and err["type"] == "PoolFull", err
    # One renders, one waits its turn (answered about a render later), one is refused at once.
    render_s = min(first.elapsed, second.elapsed)
    assert max(first.elapsed, second.elapsed) > 1.5 * render_s
    # (refused at once: well under one render, where waiting for a slot would take at least one)
    assert refused.elapsed < 0.5 * render_s, (refused.elapsed, render_s)
    print(f"queue-full 503 in {refused.elapsed * 1000:.1f} ms; renders {first.elapsed:.2f} s / {second.elapsed:.2f} s")
    _assert_whole(solo)


def test_jobs_submitted_at_once_are_admitted_up_to_the_queue_bound(solo) -> None:
    """Jobs submitted in one step of the event loop (as a batch's views are): one for the idle worker, one for
    the queue's place, the third refused. A job handed to a worker counts from the hand-over, before the
    worker's slot runs: counted only once it ran, the third was admitted too."""
    import asyncio

    from service.render.job import MeshData, RenderJob
    from service.render.pool import PoolFull
    from service.scene.samples import get_sample
    from tests.conftest import make_camera

    _assert_whole(solo)
    g = get_sample("still-life").geometry
    cam = make_camera(g, (2.6, 2.2, 3.2), (0.0, 0.5, -0.5), width=48, height=48)
    job = RenderJob(g.mesh_id, cam, "hemisphere", 8, 0.5, True, ("ao",), mesh=MeshData.of(g))

    async def burst() -> list[str]:
        pool = solo.app.state.pool
        outcomes, futures = [], []
        for _ in range(3):
            try:
                futures.append(pool.submit(job, job.mesh))
                outcomes.append("admitted")
            except PoolFull:
                outcomes.append("refused")
        results = await asyncio.gather(*futures, return_exceptions=True)
        assert all(isinstance(r, dict) for r in results), results
        return outcomes

    assert solo.portal.call(burst) == ["admitted", "admitted", "refused"]
    _assert_whole(solo)


# -- deadlines --------------------------------------------------------------------------------------------
DEADLINE_S = 1.0
TOO_HEAVY = {"width": 2048, "height": 2048, "samples": 256}  # ~9 s here: far past the deadline


@pytest.fixture(scope="module")
def hurried() -> Iterator[TestClient]:
    app = create_app(Settings(_env_file=None, workers=1, queue_size=4, request_timeout_s=DEADLINE_S))
    with TestClient(app) as c:
        yield c


def test_render_past_its_deadline_is_a_504_and_the_worker_is_replaced(hurried) -> None:
    pool = hurried.app.state.pool
    pid0, restarts0 = _pid(hurried), pool.restarts
    t0 = time.monotonic()
    r = hurried.post("/v1/render", data=_params(TOO_HEAVY))
    elapsed = time.monotonic() - t0
    assert r.status_code == 504, r.text[:300]
    err = _error(r)
    assert err["loc"] == ["pool"] and "did not finish within 1 s" in err["msg"], err
    # The answer comes at the deadline, not after the ~9 s render; the worker is replaced right after.
    assert elapsed < DEADLINE_S + 2, elapsed
    wait_until(lambda: pool.restarts == restarts0 + 1, what="the stuck worker to be replaced")
    wait_until(lambda: _pid(hurried) not in (None, pid0), what="a new worker process")
    _assert_whole(hurried)
    assert hurried.post("/v1/render", data=_params(SMALL)).status_code == 200


def test_job_still_queued_at_its_deadline_is_a_504_and_never_rendered(hurried) -> None:
    pool = hurried.app.state.pool
    jobs_before = pool.workers[0].jobs_done
    heavy = Call(lambda: hurried.post("/v1/render", data=_params(TOO_HEAVY)))
    heavy.start()
    wait_until(lambda: _busy(hurried), what="the heavy render to start")
    queued = hurried.post("/v1/render", data=_params(SMALL))
    assert queued.status_code == 504, queued.text[:300]
    assert "while it was queued" in _error(queued)["msg"]
    assert heavy.result().status_code == 504
    assert pool.workers[0].jobs_done == jobs_before  # neither job reached a finished render
    _assert_whole(hurried)


# -- a real server: clients that go away, graceful shutdown, no GL --------------------------------------
def _readyz(url: str) -> dict:
    return httpx.get(url + "/readyz", timeout=5).json()


def _post(url: str, p: dict, timeout: float = 120) -> httpx.Response:
    return httpx.post(url + "/v1/render", data=_params(p), timeout=timeout)


def test_client_that_disconnects_frees_its_queue_slot() -> None:
    longer = {"width": 1536, "height": 1536, "samples": 256}  # ~5 s here
    with ServerProcess(workers=1, queue_size=1) as s:
        first = Call(lambda: _post(s.url, longer))
        first.start()
        wait_until(lambda: _readyz(s.url)["busy"] == 1, what="the first render to start")
        # A second client queues behind it, gives up after 0.5 s and closes its connection.
        with pytest.raises(httpx.TimeoutException):
            _post(s.url, {**longer, "samples": 255}, timeout=0.5)
        time.sleep(0.5)  # the server polls for disconnects every 0.1 s
        # Its place in the queue is free again: a third client is accepted (not 503) and rendered next.
        sent = time.monotonic()
        third = _post(s.url, SMALL)
        answered = time.monotonic()
        assert first.result().status_code == 200
        assert third.status_code == 200, f"the gone client still holds the queue: {third.status_code} {third.text}"
        # Rendered right after the first, not after the abandoned job as well.
        queue_s = third.json()["meta"]["timings_ms"]["queue"] / 1000
        render_s = first.elapsed
        assert queue_s < (first.done_at - sent) + 0.5 * render_s, (queue_s, first.done_at - sent, render_s)
        assert answered - first.done_at < 0.5 * render_s
        ready = _readyz(s.url)
        assert ready["busy"] == 0 and ready["queued"] == 0, ready


def test_sigterm_drains_the_render_in_flight_then_exits_cleanly() -> None:
    s = ServerProcess(workers=1).wait_ready()
    try:
        workers = render_worker_pids(s.proc.pid)
        assert len(workers) == 1, child_pids(s.proc.pid)
        call = Call(lambda: _post(s.url, HEAVY))
        call.start()
        wait_until(lambda: _readyz(s.url)["busy"] == 1, what="the render to start")
        s.proc.send_signal(signal.SIGTERM)
        signalled = time.monotonic()
        r = call.result(timeout=60)
        assert r.status_code == 200, r.text[:300]
        assert r.json()["meta"]["width"] == HEAVY["width"]
        # New connections are refused while it drains and after.
        with pytest.raises(httpx.TransportError):
            httpx.get(s.url + "/healthz", timeout=2)
        rc = s.proc.wait(timeout=30)
        exited = time.monotonic()
        # uvicorn re-raises the SIGTERM it handled once the graceful shutdown is done, so a clean stop
        # ends "killed by SIGTERM" (shell status 143); anything else (1, 3, SIGKILL) is a failure.
        assert rc in (0, -signal.SIGTERM), (rc, s.output()[-3000:])
        assert "Traceback" not in s.output(), s.output()[-3000:]
        assert exited - call.done_at < 10, exited - call.done_at
        # The pool was closed, not abandoned: its worker is gone with it.
        wait_until(
            lambda: not [p for p in workers if Path(f"/proc/{p}").exists()], 5, "the render worker to exit with it"
        )
        print(
            f"SIGTERM -> in-flight render answered 200 after {call.done_at - signalled:.2f} s -> "
            f"exit (rc {rc}) {exited - call.done_at:.2f} s later"
        )
    finally:
        s.stop()


def test_no_gl_context_fails_startup_clearly(monkeypatch) -> None:
    # Point the GL vendor-neutral EGL loader at no vendor at all: what a host without a working EGL driver
    # (say, a GPU node missing its ICD file) looks like. The workers inherit the server's environment.
    monkeypatch.setenv("__EGL_VENDOR_LIBRARY_FILENAMES", "/nonexistent/egl_vendor.json")
    monkeypatch.delenv("__EGL_VENDOR_LIBRARY_DIRS", raising=False)
    t0 = time.monotonic()
    s = ServerProcess(workers=2, worker_start_timeout_s=30)
    try:
        try:
            rc = s.proc.wait(timeout=45)
        except Exception:
            pytest.fail("the server neither became ready nor exited: a hang instead of a clear failure")
        elapsed = time.monotonic() - t0
        out = s.output()
        assert rc != 0, out
        assert "could not create a GL context" in out, (rc, out[-2000:])
        assert elapsed < 30, elapsed
    finally:
        s.stop()
