"""A file that is not Y up (many STL files and Blender exports are Z up): ``params.up``, through the API.

The yardstick: Spot turned Z up (x, y, z -> x, -z, y: +y becomes +z and its front, +z, becomes -y, Blender's
front) and rendered with ``"up": [0, 0, 1]`` is the Y-up original rendered with the defaults. The whole
scene turns rigidly with the file (bounding box, framing, orbit, ground, look-at), so the images agree up to
rounding; with the default up the turned file shows another view."""

from __future__ import annotations

import base64
import io
import json

import numpy as np
import pytest

from service.render.images import decode_png
from tests.api.test_bakes_api import finish, submit
from tests.conftest import project_mesh

Z_UP = [0.0, 0.0, 1.0]


def _turned_obj(text: str) -> bytes:
    """The OBJ with its positions and normals turned from Y up to Z up."""
    out = []
    for line in text.splitlines():
        head, *rest = line.split()
        if head in ("v", "vn"):
            x, y, z = (float(c) for c in rest[:3])
            line = f"{head} {x!r} {-z!r} {y!r}"
        out.append(line)
    return ("\n".join(out) + "\n").encode()


SPOT = project_mesh("spot.obj").read_text()
Y_FILE = ("spot.obj", SPOT.encode())
Z_FILE = ("spot_z_up.obj", _turned_obj(SPOT))
# The hemisphere: screen-space and deterministic, so the two agree texel for texel (rtao's rays are drawn in a
# frame of the world, which turns with the file).
BASE = {"width": 96, "height": 72, "method": "hemisphere", "outputs": ["ao", "normal"]}


def _render(client, params: dict, mesh: tuple[str, bytes]) -> tuple[dict, dict[str, np.ndarray]]:
    r = client.post("/v1/render", data={"params": json.dumps(params)}, files={"mesh": mesh})
    assert r.status_code == 200, r.text
    body = r.json()
    results = body.get("results", [body])
    return body, {
        f"{i}:{k}": decode_png(base64.b64decode(v)).astype(np.float64)
        for i, res in enumerate(results)
        for k, v in res["images"].items()
    }


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        diff = np.abs(a[k] - b[k])
        # rounding moves a silhouette texel or an 8-bit code here and there, no more
        assert (diff > 2).mean() < 0.01 and diff.mean() < 0.1, (k, (diff > 2).mean(), diff.mean())


def _differ(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert any((np.abs(a[k] - b[k]) > 2).mean() > 0.05 for k in a)


@pytest.mark.parametrize(
    "extra",
    [{}, {"orbit": {"n": 3}}, {"ground": True}, {"camera": {"eye": [2.0, -2.2, 0.6], "target": [0, 0, 0]}}],
    ids=["framing", "orbit", "ground", "look-at"],
)
def test_a_z_up_file_with_up_renders_as_its_y_up_original(client, extra) -> None:
    # the look-at case: the eye turned too ([2, 0.6, 2.2] -> [2, -2.2, 0.6]); its up, not given, is params.up
    y_extra = {"camera": {"eye": [2.0, 0.6, 2.2], "target": [0, 0, 0]}} if "camera" in extra else extra
    _, original = _render(client, {**BASE, **y_extra}, Y_FILE)
    body, turned = _render(client, {**BASE, **extra, "up": Z_UP}, Z_FILE)
    _same(original, turned)
    _, wrong = _render(client, {**BASE, **extra}, Z_FILE)  # the turned file, Y up assumed: another view
    _differ(original, wrong)
    if not extra:  # the note names the eye; it stands on the mesh's front (-y), a little to +x and above
        note = body["meta"]["note"]
        eye = json.loads(note.split("framed from eye ")[1].split(" towards")[0])
        assert eye[0] > 0 and eye[1] < 0 and eye[2] > 0, note
        assert "give up" not in note  # the hint is for requests that left up to the default


def test_the_framing_note_hints_at_up_when_it_was_left_to_the_default(client) -> None:
    body, _ = _render(client, BASE, Z_FILE)
    assert "(Y up; give up, e.g. [0, 0, 1], for a file that is not)" in body["meta"]["note"]


def test_up_is_a_direction_of_any_length(client) -> None:
    _, unit = _render(client, {**BASE, "up": Z_UP}, Z_FILE)
    _, huge = _render(client, {**BASE, "up": [0, 1e-300, 1e308]}, Z_FILE)  # its length overflows a float
    _same(unit, huge)


def test_a_camera_or_ground_that_names_its_own_up_keeps_it(client) -> None:
    cam = {"eye": [2.0, 0.6, 2.2], "target": [0, 0, 0], "up": [0, 1, 0]}
    _, own = _render(client, {**BASE, "camera": cam}, Y_FILE)
    _, with_up = _render(client, {**BASE, "camera": cam, "up": [1, 0, 0]}, Y_FILE)
    _same(own, with_up)
    ground = {"camera": cam, "ground": {"normal": [0, 1, 0]}}
    body, plain = _render(client, {**BASE, **ground}, Y_FILE)
    turned, also = _render(client, {**BASE, **ground, "up": Z_UP}, Y_FILE)
    _same(plain, also)
    assert body["meta"]["ground"] == turned["meta"]["ground"]


@pytest.mark.parametrize(
    ("params", "loc", "words"),
    [
        ({"up": [0, 0, 0]}, ["params", "up"], "non-zero direction"),
        ({"up": [0, 1]}, ["params", "up"], "3 numbers"),
        # a look-at straight down, its up the request's +y: that field is the one to change
        ({"camera": {"eye": [0, 3, 0], "target": [0, 0, 0]}}, ["params", "up"], "parallel"),
        ({"camera": {"eye": [0, 3, 0], "target": [0, 0, 0], "up": [0, 1, 0]}}, ["params", "camera", "up"], "parallel"),
    ],
)
def test_a_bad_up_is_a_422_naming_the_field(client, params, loc, words) -> None:
    r = client.post("/v1/render", data={"params": json.dumps({**BASE, **params})}, files={"mesh": Y_FILE})
    assert r.status_code == 422, r.text
    d = r.json()["detail"][0]
    assert d["loc"] == loc and words in d["msg"], d


def test_a_bake_s_ground_faces_up(client) -> None:
    """The bake's floor (render/bake.py: ground_quad) under the Z-up file along -z: AO per vertex as the Y-up
    original's, within the rays' noise (their frames turn with the file). Y up assumed, the floor lies along
    the turned mesh's front instead and its hooves come out open."""
    bake = {"outputs": ["vertex"], "samples": 64, "ground": True}

    def vertex_ao(params: dict, mesh: tuple[str, bytes]) -> np.ndarray:
        done = finish(client, submit(client, params, mesh[1], mesh[0]).json()["bake_id"])
        assert done["status"] == "done", done
        return np.load(io.BytesIO(client.get(done["result"]["vertex_ao.npy"]).content))

    original = vertex_ao(bake, Y_FILE)
    turned = vertex_ao({**bake, "up": Z_UP}, Z_FILE)
    wrong = vertex_ao(bake, Z_FILE)
    y = np.array([float(line.split()[2]) for line in SPOT.splitlines() if line.startswith("v ")])
    assert original.shape == turned.shape == y.shape
    assert np.abs(original - turned).mean() < 0.03 and np.corrcoef(original, turned)[0, 1] > 0.97
    hooves = y < y.min() + 0.02 * np.ptp(y)
    assert hooves.sum() > 10 and wrong[hooves].mean() > original[hooves].mean() + 0.1
