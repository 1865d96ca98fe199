"""Property-based fuzzing of every endpoint from the OpenAPI schema (schemathesis): no server error, ever."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import schemathesis
from hypothesis import HealthCheck, settings

from roar.api import create_app
from roar.settings import Settings
from tests.api.conftest import seeded_api

schema = schemathesis.openapi.from_dict(create_app(Settings(database_url="postgresql://unused@/x")).openapi())


@pytest.fixture(scope="module")
def live(pg_server) -> Iterator[tuple[str, str]]:
    with seeded_api(pg_server) as api:
        yield api.url, api.key


@schema.parametrize()
@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_input_makes_a_server_error(case, live):
    url, key = live
    response = case.call(base_url=url, headers={"X-API-Key": key})
    assert response.status_code < 500, f"{case.method} {case.formatted_path} → {response.status_code}: {response.text}"
    if response.status_code < 300:
        case.validate_response(response)  # the body matches the documented schema
