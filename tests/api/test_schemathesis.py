"""Schemathesis against the committed openapi/openapi.json, through the ASGI app with a real 1-worker pool.

Every operation gets a bounded, derandomized set of generated requests (the examples, coverage and fuzzing
phases; ``MAX_EXAMPLES`` per phase), and every answer must be: no 5xx, a status the document lists, and
a body that matches the document's schema for that status. A failure is a real disagreement between the
service and its published contract - fix the service or the schema, never this test.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error, response_schema_conformance, status_code_conformance

from service.api.app import create_app
from service.settings import Settings

OPENAPI = Path(__file__).resolve().parents[2] / "openapi" / "openapi.json"
MAX_EXAMPLES = 30
CHECKS = [not_a_server_error, response_schema_conformance, status_code_conformance]
ANSWERS: list[tuple[str, int]] = []  # (operation, status) of every call, for the last test

schema = schemathesis.openapi.from_path(OPENAPI)


@pytest.fixture(scope="module")
def app():
    # Schemathesis' ASGI transport runs the app's lifespan itself (once per app object, in its own event
    # loop), so the pool really starts and renders really run; the module's teardown stops it.
    from schemathesis.python.asgi import shutdown_lifespans

    # JSON bodies follow the RenderParams schema, so many generated requests are valid renders: the limits
    # keep each one small (the default 512² sample still renders) and the run within a minute or two.
    limits = {"max_cameras": 4, "max_samples": 32, "max_reference_rays": 64, "bake_max_samples": 16}
    app = create_app(Settings(_env_file=None, workers=1, queue_size=4, **limits))
    yield app
    shutdown_lifespans()


@schema.parametrize()
@settings(
    max_examples=MAX_EXAMPLES,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large],
)
def test_api_conforms_to_its_document(case, app) -> None:
    response = case.call_and_validate(app=app, checks=CHECKS)
    ANSWERS.append((case.operation.label, response.status_code))


def test_the_fuzzing_really_rendered() -> None:
    # Generated params are mostly invalid, but an absent or empty one renders the sample scene: some of the
    # calls above must have gone through the real pool, or the run proved nothing about the render routes.
    rendered = {label for label, status in ANSWERS if status == 200 and "/v1/render" in label}
    assert {"POST /v1/render", "POST /v1/render/{output}.png"} <= rendered, sorted(set(ANSWERS))
