"""The `ssao-service` command: a flag for every request field (format, choices, default in --help), one clear
line and exit status 2 for a user's mistake, 1 for a server or network failure, a traceback only with
--debug, and a fresh output folder per run unless --overwrite."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from service.cli import build_parser, main
from service.cli.flags import FIELD_FLAGS, params_from_args
from service.render.methods import METHODS
from service.request.params import RenderParams
from tests.conftest import free_port, torus_obj

EXE = str(Path(sys.executable).with_name("ssao-service"))


def _help(*command: str) -> str:
    return subprocess.run([EXE, *command, "--help"], capture_output=True, text=True, check=True).stdout


def test_every_request_field_has_a_flag() -> None:
    assert set(FIELD_FLAGS) == set(RenderParams.model_fields), "a RenderParams field needs a CLI flag"
    text = _help("render")
    for field, flags in FIELD_FLAGS.items():
        for flag in flags.replace(", or ", "/").split("/"):
            assert flag in text, (field, flag)


def test_help_gives_formats_choices_and_defaults() -> None:
    text = " ".join(_help("render").split())  # argparse wraps lines
    assert "``" not in text and "``" not in _help()
    for piece in (
        "--eye X,Y,Z",
        "--intrinsics FX,FY,CX,CY",
        "--camera-to-world M00,M01,...,M33",
        "--method {" + ",".join((*METHODS, "auto")) + "}",
        "--normal-encoding {camera,view}",
        "--quality {low,medium,high,ultra}",
        "--sample {still-life,cornell-box,stairs,crease}",
        "(default: 512)",  # width, height
        "default: the most accurate method the measured chart offers",
        "(default: camera)",
        "(default: ao,normal,depth)",
        ">= 0 and <= 0.5 (default: 0.0)",  # guard band
        'method "auto" only',  # target_psnr
        'method "gtao" only',  # thickness
    ):
        assert piece in text, piece


def test_the_flags_make_the_params_the_service_takes() -> None:
    parser = build_parser()
    argv = [
        "render",
        "--eye=-1,2,3",
        "--target",
        "0,0.5,0",
        "--up",
        "0,0,1",
        "--intrinsics",
        "400,400,128,96",
        "--width",
        "256",
        "--height",
        "192",
        "--method",
        "gtao",
        "--quality",
        "high",
        "--radius",
        "0.3",
        "--thickness",
        "0.7",
        "--guard-band",
        "0.1",
        "--normal-encoding",
        "view",
        "--near",
        "0.5",
        "--far",
        "20",
        "--normals",
        "smooth",
        "--crease-angle-deg",
        "45",
        "--outputs",
        "ao,depth",
        "--no-blur",
        "--sample",
        "crease",
    ]
    p = params_from_args(parser.parse_args(argv))
    assert p["camera"] == {
        "eye": [-1.0, 2.0, 3.0],
        "target": [0.0, 0.5, 0.0],
        "intrinsics": {"fx": 400.0, "fy": 400.0, "cx": 128.0, "cy": 96.0},
    }
    assert p["up"] == [0.0, 0.0, 1.0]  # the world's: the look-at takes it (service/request/plan.py)
    model = RenderParams.model_validate(p)  # what the flags make, the service takes
    assert (model.method, model.quality, model.thickness, model.guard_band) == ("gtao", "high", 0.7, 0.1)
    assert model.outputs == ["ao", "depth"] and model.blur is False and model.normal_encoding == "view"
    pose = params_from_args(parser.parse_args(["render", "--camera-to-world", ",".join(["1", "0", "0", "0"] * 4)]))
    assert len(pose["camera"]["camera_to_world"]) == 4
    orbit = params_from_args(parser.parse_args(["render", "--orbit", "8", "--first", "2", "--count", "3"]))
    assert orbit["orbit"] == {"n": 8, "first": 2, "count": 3}
    auto = params_from_args(parser.parse_args(["render", "--method", "auto", "--target-psnr", "30"]))
    assert RenderParams.model_validate(auto).target_psnr == 30
    # Nothing given: nothing sent, so the service's own defaults apply.
    assert params_from_args(parser.parse_args(["render"])) == {}


def _run(argv: list[str], capsys) -> tuple[int, str]:
    rc = main(argv)
    err = capsys.readouterr().err
    return rc, err


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["render", "--sample", "crease", "--width", "0"], "params.width: Input should be greater than or equal to 1"),
        (
            ["render", "--sample", "crease", "--thickness", "0.5"],
            'params.thickness: thickness applies to method "gtao"',
        ),
        (["render", "/no/such/mesh.obj", "--eye", "1,1,1"], "mesh file /no/such/mesh.obj does not exist"),
        (["render", "--target", "1,2,3"], "--target needs --eye"),
        (["render", "--first", "2"], "need --orbit N"),
        (["render", "--mesh-id", "abc"], "--mesh-id names a mesh cached on a server: give --url too"),
        (["render", "--cameras", "/no/such.json"], "--cameras: cannot read /no/such.json"),
    ],
)
def test_a_users_mistake_is_one_line_and_exit_2(capsys, tmp_path, argv, words) -> None:
    rc, err = _run([*argv, "--out-dir", str(tmp_path / "out")], capsys)
    assert rc == 2, err
    assert err.count("\n") == 1 and err.startswith("ssao-service render: ") and words in err, err
    assert not (tmp_path / "out").exists()  # nothing written for a refused request


def test_a_bad_mesh_file_is_exit_2(capsys, tmp_path) -> None:
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nf 1 2 9\n")
    rc, err = _run(["render", str(bad), "--eye", "0,0,3", "--out-dir", str(tmp_path / "o")], capsys)
    assert rc == 2 and err.startswith("ssao-service render: the mesh cannot be read: ") and err.count("\n") == 1


@pytest.mark.parametrize(
    "argv", [["render", "--eye", "1,2"], ["render", "--method", "magic"], ["rendr"], ["render", "--width", "x"]]
)
def test_a_bad_flag_is_one_line_and_exit_2(argv) -> None:
    r = subprocess.run([EXE, *argv], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--help" in r.stderr, r.stderr
    assert "usage:" not in r.stderr


def test_a_server_that_is_down_is_one_line_exit_1_and_a_traceback_only_with_debug() -> None:
    url = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    plain = subprocess.run([EXE, "render", "--sample", "crease", "--url", url], capture_output=True, text=True)
    assert plain.returncode == 1, plain.stderr
    assert plain.stderr.count("\n") == 1 and "Traceback" not in plain.stderr
    assert f"cannot reach the service at {url}" in plain.stderr and "ssao-service serve" in plain.stderr
    debug = subprocess.run(
        [EXE, "render", "--sample", "crease", "--url", url, "--debug"], capture_output=True, text=True
    )
    assert debug.returncode == 1 and "Traceback" in debug.stderr and "ConnectError" in debug.stderr


def _against(monkeypatch, transport_client: httpx.Client) -> None:
    import service.client as client_module

    monkeypatch.setattr(client_module.httpx, "Client", lambda **kw: transport_client)
    monkeypatch.setattr(client_module.Client, "close", lambda self: None)


def test_the_services_refusal_names_the_field_and_is_exit_2(client, monkeypatch, capsys, tmp_path) -> None:
    _against(monkeypatch, client)
    rc, err = _run(["render", "--width", "0", "--url", "http://testserver", "--out-dir", str(tmp_path)], capsys)
    # Before: "ServiceError: HTTP 422: Input should be greater than or equal to 1" and a traceback.
    assert rc == 2
    assert err == (
        "ssao-service render: the service answered HTTP 422: params.width: Input should be greater than or equal to 1\n"
    )


def test_a_server_failure_is_exit_1(monkeypatch, capsys, tmp_path) -> None:
    def busy(request: httpx.Request) -> httpx.Response:
        body = {"detail": [{"loc": ["pool"], "msg": "every worker is busy", "type": "PoolBusy"}]}
        return httpx.Response(503, json=body, headers={"Retry-After": "1"})

    _against(monkeypatch, httpx.Client(transport=httpx.MockTransport(busy), base_url="http://testserver"))
    rc, err = _run(["render", "--sample", "crease", "--url", "http://testserver", "--out-dir", str(tmp_path)], capsys)
    assert rc == 1 and err == "ssao-service render: the service answered HTTP 503: pool: every worker is busy\n"


def test_each_run_gets_a_fresh_folder_unless_overwrite(client, monkeypatch, capsys, tmp_path) -> None:
    _against(monkeypatch, client)
    mesh = tmp_path / "torus.obj"
    mesh.write_bytes(torus_obj())
    base = ["render", str(mesh), "--eye", "0,2,3", "--width", "24", "--height", "16", "--url", "http://testserver"]
    out = tmp_path / "out"
    folders = []
    for extra in ([], [], ["--outputs", "depth"], ["--overwrite", "--outputs", "ao"]):
        assert main([*base, "--out-dir", str(out), *extra]) == 0
        folders.append(Path(capsys.readouterr().out.strip()))  # stdout: the folder written
    assert folders == [out, tmp_path / "out-2", tmp_path / "out-3", out]
    assert sorted(p.name for p in (tmp_path / "out-3").iterdir()) == ["depth.png", "meta.json"]
    # --overwrite wrote the AO and meta into the first folder; its normal and depth from run 1 stay.
    assert json.loads((out / "meta.json").read_text())["timings_ms"].get("ao") is not None
    assert sorted(p.name for p in out.iterdir()) == ["ao.png", "depth.png", "meta.json", "normal.png"]
