"""The viewer page (GET /) and the API docs in a real browser: Playwright drives Debian's Chromium
(packages/apt-test.txt; never a downloaded browser) against a real `ssao-service serve`. The page renders a
sample and an uploaded mesh, the images decode, a mouse drag orbits the camera, and no request leaves the
machine."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import urlsplit

import pytest

from tests.conftest import ServerProcess, project_mesh

CHROMIUM = os.environ.get("SSAO_TEST_CHROMIUM", "/usr/bin/chromium")
# No sandbox (CI runs as root in a container), no GPU, and none of Chromium's own background traffic.
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
SCREENSHOTS = Path(os.environ.get("SSAO_TEST_SCREENSHOTS", "/tmp/ssao-viewer-screenshots"))
LOCAL = {"127.0.0.1", "localhost", "::1"}


@pytest.fixture(scope="module")
def server() -> Iterator[ServerProcess]:
    with ServerProcess(workers=1) as s:
        yield s


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).is_file():
        pytest.fail(f"{CHROMIUM} is missing: `bash scripts/bootstrap.sh --test` installs Debian's chromium")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


class Traffic:
    """Every request the page makes; anything for another host is stopped here and remembered."""

    def __init__(self, page, origin: str) -> None:
        self.origin = origin
        self.seen: list[str] = []
        self.foreign: list[str] = []
        self.blocked_by_csp: list[str] = []
        page.on("request", lambda r: self.seen.append(r.url))
        page.on("requestfailed", self._failed)
        page.route("**/*", self._route)

    def _route(self, route) -> None:
        url = route.request.url
        if urlsplit(url).scheme in ("http", "https") and urlsplit(url).hostname not in LOCAL:
            self.foreign.append(url)
            route.abort()
        else:
            route.continue_()

    def _failed(self, request) -> None:
        if request.failure == "csp":  # the page's policy stopped it before any network traffic
            self.blocked_by_csp.append(request.url)

    def left_the_machine(self) -> list[str]:
        return [
            u
            for u in self.seen
            if urlsplit(u).scheme in ("http", "https", "ws", "wss")
            and urlsplit(u).hostname not in LOCAL
            and u not in self.blocked_by_csp
        ] + self.foreign


def _wait_renders(page, n: int) -> None:
    page.wait_for_selector(f"[data-testid=status][data-renders='{n}']", timeout=120_000)


def _decoded(page, testid: str) -> tuple[int, int]:
    return page.eval_on_selector(
        f"[data-testid={testid}]", "img => img.complete ? [img.naturalWidth, img.naturalHeight] : [0, 0]"
    )


def _params_sent(page) -> dict:
    return json.loads(page.inner_text("[data-testid=params]"))


def test_the_viewer_renders_a_sample_and_an_uploaded_mesh_and_orbits(server, browser) -> None:
    page = browser.new_page(viewport={"width": 1500, "height": 950})
    traffic = Traffic(page, server.url)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url + "/")
    _wait_renders(page, 1)  # the first sample at once

    # A sample, with a method and outputs chosen, through the Render button.
    page.select_option("[data-testid=sample-select]", "cornell-box")
    _wait_renders(page, 2)
    page.select_option("[data-testid=method-select]", "gtao")
    _wait_renders(page, 3)
    page.click("[data-testid=render-button]")
    _wait_renders(page, 4)
    sent = _params_sent(page)
    assert sent["sample"] == "cornell-box" and sent["method"] == "gtao", sent
    for testid in ("ao-image", "normal-image", "depth-image"):
        assert _decoded(page, testid) == [sent["width"], sent["height"]], testid
    meta = json.loads(page.inner_text("[data-testid=meta]"))
    assert meta["method"] == "gtao" and meta["sample"] == "cornell-box"
    assert "ao" in page.inner_text("[data-testid=timings]")  # the stage timings are shown
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / "viewer-sample.png"))

    # An uploaded mesh: uploaded once (/v1/meshes), then rendered by id.
    page.set_input_files("[data-testid=mesh-input]", str(project_mesh("spot.obj")))
    _wait_renders(page, 5)
    sent = _params_sent(page)
    assert "mesh_id" in sent and "sample" not in sent, sent
    meta = json.loads(page.inner_text("[data-testid=meta]"))
    assert meta["triangles"] == 5856 and meta["coverage"] > 0.1  # framed: Spot fills a good part of the view
    assert all(_decoded(page, t)[0] > 0 for t in ("ao-image", "normal-image", "depth-image"))

    # Drag on an image: the camera orbits (a new eye, the same target) and the view is rendered again.
    box = page.locator("[data-testid=ao-image]").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 120, y + 30, steps=12)
    page.mouse.up()
    page.wait_for_function(
        "n => Number(document.querySelector('[data-testid=status]').dataset.renders) > n "
        "&& document.querySelector('[data-testid=status]').dataset.state === 'done'",
        arg=5,
        timeout=120_000,
    )
    page.wait_for_timeout(500)  # a last debounced render may follow: let it land
    page.wait_for_function("document.querySelector('[data-testid=status]').dataset.state === 'done'")
    moved = _params_sent(page)
    assert moved["camera"]["target"] == sent["camera"]["target"]
    assert moved["camera"]["eye"] != sent["camera"]["eye"]
    renders = int(page.get_attribute("[data-testid=status]", "data-renders"))
    assert renders <= 5 + 4, renders  # debounced: a 12-step drag is a few renders, not one a step
    page.screenshot(path=str(SCREENSHOTS / "viewer-spot.png"))

    # Outputs: unticking normal and depth renders the AO alone.
    page.uncheck("[data-testid=output-normal]")
    page.uncheck("[data-testid=output-depth]")
    page.wait_for_function(
        "n => Number(document.querySelector('[data-testid=status]').dataset.renders) >= n "
        "&& document.querySelector('[data-testid=status]').dataset.state === 'done'",
        arg=renders + 2,
        timeout=120_000,
    )
    assert _params_sent(page)["outputs"] == ["ao"]
    assert _decoded(page, "ao-image")[0] > 0 and _decoded(page, "normal-image") == [0, 0]

    assert not errors, errors
    assert not traffic.left_the_machine(), traffic.left_the_machine()
    assert any(u.endswith("/v1/meshes") for u in traffic.seen) and any(u.endswith("/v1/render") for u in traffic.seen)
    page.close()


def test_a_z_up_file_is_framed_and_orbited_about_z(server, browser, tmp_path) -> None:
    """The Up choice: a Z-up STL (Spot turned, as tests/api/test_up.py does) framed again about +z and sent
    with params.up, so that its look-at stands above the mesh along z, in front of it (-y), and a drag keeps
    that height."""
    import trimesh

    spot = trimesh.load(project_mesh("spot.obj"), force="mesh")
    spot.apply_transform([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])  # +y -> +z, +z -> -y
    path = tmp_path / "spot_z_up.stl"
    spot.export(path)
    page = browser.new_page(viewport={"width": 1500, "height": 950})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url + "/")
    _wait_renders(page, 1)
    page.set_input_files("[data-testid=mesh-input]", str(path))
    _wait_renders(page, 2)
    assert "up" not in _params_sent(page)  # Y up until asked
    page.select_option("[data-testid=up-select]", "z")
    _wait_renders(page, 3)
    sent = _params_sent(page)
    eye, target = sent["camera"]["eye"], sent["camera"]["target"]
    assert sent["up"] == [0, 0, 1], sent
    assert eye[2] > target[2] and eye[1] < target[1], sent  # above along z, on the front's side (-y)
    height = (eye[2] - target[2]) / sum((a - b) ** 2 for a, b in zip(eye, target, strict=True)) ** 0.5
    assert abs(height - 0.342) < 0.01, height  # the page's framing: 20 degrees above the horizon (sin 20°)
    meta = json.loads(page.inner_text("[data-testid=meta]"))
    assert meta["coverage"] > 0.1, meta  # the mesh fills a good part of the view
    # a horizontal drag turns the eye about z: its height over the target stays
    box = page.locator("[data-testid=ao-image]").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 100, y, steps=5)
    page.mouse.up()
    page.wait_for_function(
        "n => Number(document.querySelector('[data-testid=status]').dataset.renders) > n "
        "&& document.querySelector('[data-testid=status]').dataset.state === 'done'",
        arg=3,
        timeout=120_000,
    )
    page.wait_for_timeout(500)
    page.wait_for_function("document.querySelector('[data-testid=status]').dataset.state === 'done'")
    moved = _params_sent(page)["camera"]
    assert moved["eye"] != eye and abs(moved["eye"][2] - eye[2]) < 1e-3, (moved, eye)
    assert not errors, errors
    page.close()


def test_a_refused_request_shows_the_services_words(server, browser) -> None:
    page = browser.new_page()
    page.goto(server.url + "/")
    _wait_renders(page, 1)
    page.select_option("[data-testid=method-select]", "auto")  # renders: auto picks its own samples
    _wait_renders(page, 2)
    page.select_option("[data-testid=quality-select]", "high")  # ... so a quality with it is refused
    page.wait_for_selector("[data-testid=status][data-state=error]", timeout=60_000)
    status = page.inner_text("[data-testid=status]")
    assert status.startswith('HTTP 422: params.quality: method "auto" chooses the samples'), status
    page.close()


@pytest.mark.parametrize(("path", "ready"), [("/docs", ".swagger-ui .info .title"), ("/redoc", "h1")])
def test_the_api_docs_work_with_no_network(server, browser, path: str, ready: str) -> None:
    page = browser.new_page(viewport={"width": 1300, "height": 900})
    traffic = Traffic(page, server.url)
    page.goto(server.url + path)
    page.wait_for_selector(ready, timeout=60_000)
    assert "ssao-service" in page.inner_text(ready)
    # The routes are listed (the document loaded and was understood): the render route's summary.
    page.get_by_text("Render AO, normal and depth as base64 PNGs").first.wait_for(timeout=60_000)
    page.screenshot(path=str(SCREENSHOTS / f"docs{path.replace('/', '-')}.png"))
    assert not traffic.left_the_machine(), traffic.left_the_machine()
    page.close()


def test_the_viewer_works_behind_api_keys(browser) -> None:
    with ServerProcess(workers=1, api_keys='["key-1"]') as keyed:
        page = browser.new_page()
        page.goto(keyed.url + "/")
        page.wait_for_selector("[data-testid=status][data-state=error]", timeout=60_000)
        assert "HTTP 401" in page.inner_text("[data-testid=status]")
        page.click("summary")  # the key field is folded away until needed
        page.fill("[data-testid=api-key-input]", "key-1")
        page.press("[data-testid=api-key-input]", "Enter")  # change: load again, with the key
        _wait_renders(page, 1)
        assert _decoded(page, "ao-image")[0] > 0
        page.close()
