"""Schemathesis fuzzes the inspection API from its own OpenAPI schema, against a real uvicorn server: no
request it makes (valid or not: random ids, objects, keypoints, decoder settings) gets a server error, and
every answer has a status code, content type and JSON body the schema declares. Bounded: a few hundred
requests in all, well under a minute.

(Schemathesis' pytest plugin does not run under pytest 9 yet, so its strategies are driven with hypothesis
directly.)"""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)
from web_support import scored_box_server


CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    with scored_box_server(tmp_path_factory) as (srv, app):
        srv.frame_id = app.state.inspector.refs[1].id
        yield srv


@pytest.fixture(scope="module")
def api_schema(fuzz_server):
    return schemathesis.openapi.from_url(fuzz_server.url + "openapi.json")


def _fuzz(strategy, examples: int) -> list[int]:
    """Run ``examples`` generated cases; the status codes they got."""
    calls: list[int] = []

    @given(case=strategy)
    @settings(max_examples=examples, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    def run(case):
        response = case.call_and_validate(checks=CHECKS, timeout=60)
        calls.append(response.status_code)

    run()
    return calls


def test_schema_covers_the_api(api_schema):
    labels = {op.ok().label for op in api_schema.get_all_operations()}
    assert {"GET /api/info", "GET /api/frames", "GET /api/frames/{frame_id}/overlay",
            "POST /api/frames/{frame_id}/decode", "GET /api/frames/{frame_id}/heatmap",
            "GET /api/frames/{frame_id}/paf", "GET /api/summary"} <= labels


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
def test_fuzzed_requests_get_no_server_error(api_schema, mode):
    assert len(_fuzz(api_schema.as_strategy(generation_mode=mode), 150)) > 50


def test_fuzzed_requests_on_a_real_frame_get_no_server_error(api_schema, fuzz_server):
    """Generated ids almost never name a frame: fix a real one so that the decoder settings, objects,
    keypoints and edges reach the decoder and the map encoders."""
    strategy = api_schema.as_strategy(path_parameters={"frame_id": fuzz_server.frame_id})
    statuses = _fuzz(strategy, 200)
    assert statuses.count(200) > 50, statuses  # most reach the code behind the id
