"""The Python client (service/client.py) against cut connections: a render whose response is cut off is sent
once more (a replica killed after its answer had begun: tests/system/test_scaleout.py), not twice."""

from __future__ import annotations

import json

import httpx
import pytest

from service.client import Client, ServiceError

BODY = {"images": {"ao": "iVBORw=="}, "meta": {"method": "hemisphere"}}


def _cutting(cuts: int, error: type[httpx.TransportError]) -> tuple[httpx.Client, list[str]]:
    """A client whose first ``cuts`` renders lose their connection mid-response; the calls it saw."""
    seen: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request.url.path)
        if len(seen) <= cuts:
            raise error("peer closed connection without sending complete message body", request=request)
        return httpx.Response(200, json=BODY)

    return httpx.Client(transport=httpx.MockTransport(handler), base_url="http://testserver"), seen


@pytest.mark.parametrize("error", [httpx.RemoteProtocolError, httpx.ReadError])
def test_a_render_cut_off_once_is_sent_again(error: type[httpx.TransportError]) -> None:
    http, seen = _cutting(1, error)
    got = Client(http=http).render({"sample": "crease", "width": 8, "height": 8})
    assert seen == ["/v1/render", "/v1/render"]
    assert got["meta"] == BODY["meta"] and got["images"]["ao"].startswith(b"\x89PNG")


def test_a_render_cut_off_twice_raises() -> None:
    http, seen = _cutting(2, httpx.RemoteProtocolError)
    with pytest.raises(httpx.RemoteProtocolError):
        Client(http=http).render({"sample": "crease"})
    assert len(seen) == 2  # once more, not a loop


def test_a_refusal_is_not_sent_again() -> None:
    seen: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request.url.path)
        return httpx.Response(422, json={"detail": [{"loc": ["width"], "msg": "too small"}]})

    http = httpx.Client(transport=httpx.MockTransport(handler), base_url="http://testserver")
    with pytest.raises(ServiceError) as err:
        Client(http=http).render({"sample": "crease", "width": 0})
    assert err.value.status == 422 and seen == ["/v1/render"]


def test_params_go_as_a_json_body_unless_a_file_goes_too(tmp_path) -> None:
    """No file to carry (a sample, a mesh_id): params are the JSON body; with a file, the multipart form."""
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return httpx.Response(200, json=BODY)

    client = Client(http=httpx.Client(transport=httpx.MockTransport(handler), base_url="http://testserver"))
    client.render({"sample": "crease", "width": 8, "height": 8})
    client.render({"width": 8, "height": 8}, mesh_id="ab" * 32)
    mesh = tmp_path / "tri.obj"
    mesh.write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    client.render({"width": 8, "height": 8}, mesh=mesh)
    by_sample, by_id, with_file = seen
    assert by_sample.headers["content-type"] == "application/json"
    assert json.loads(by_sample.content) == {"sample": "crease", "width": 8, "height": 8}
    assert by_id.headers["content-type"] == "application/json" and json.loads(by_id.content)["mesh_id"] == "ab" * 32
    assert with_file.headers["content-type"].startswith("multipart/form-data")
