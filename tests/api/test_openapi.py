"""Property-based fuzzing of every endpoint from the OpenAPI schema (schemathesis): no server error, ever.

Every answer is also bounded: an error body stays small whatever was sent, and no request holds the server
for long. Beyond what the schema allows, each array of each request body is sent far over its documented
``maxItems`` (issue 23: 500,000 items in ``required`` froze the API for 30 s and answered 76 MB).
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from roar.api import create_app
from roar.settings import Settings
from tests.api.conftest import seeded_api

OPENAPI = create_app(Settings(database_url="postgresql://unused@/x")).openapi()
schema = schemathesis.openapi.from_dict(OPENAPI)
ERROR_BODY_LIMIT = 64 * 1024  # bytes: an error answer names the first problems and counts the rest
ANSWER_SECONDS = 10.0  # generous on a loaded 2-core machine; the attack took 30 s and 58 s


def resolve(node: dict) -> dict:
    while "$ref" in node:
        node = OPENAPI["components"]["schemas"][node["$ref"].rsplit("/", 1)[1]]
    return node


def arrays(node: dict, path: tuple = ()) -> Iterator[tuple[tuple, dict]]:
    """Every array a request body may hold, with the path of property names (``[]`` for an item) to it."""
    node = resolve(node)
    for option in node.get("anyOf", []) + node.get("oneOf", []) + node.get("allOf", []):
        yield from arrays(option, path)
    if node.get("type") == "array":
        yield path, node
        yield from arrays(node.get("items", {}), (*path, "[]"))
    for name, child in node.get("properties", {}).items():
        yield from arrays(child, (*path, name))


REQUEST_ARRAYS = [
    (route, method.upper(), path, node)
    for route, methods in OPENAPI["paths"].items()
    for method, operation in methods.items()
    if "requestBody" in operation
    for path, node in arrays(operation["requestBody"]["content"]["application/json"]["schema"])
]


def test_every_array_of_every_request_body_is_bounded():
    assert REQUEST_ARRAYS, "the walk found no arrays: it is broken"
    unbounded = [f"{method} {route} {'.'.join(path)}" for route, method, path, node in REQUEST_ARRAYS
                 if "maxItems" not in node]  # fmt: skip
    assert unbounded == []


@pytest.fixture(scope="module")
def live(pg_server) -> Iterator[tuple[str, str]]:
    with seeded_api(pg_server) as api:
        yield api.url, api.key


@schema.parametrize()
@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_input_makes_a_server_error(case, live):
    url, key = live
    started = time.monotonic()
    response = case.call(base_url=url, headers={"X-API-Key": key})
    assert time.monotonic() - started < ANSWER_SECONDS
    assert response.status_code < 500, f"{case.method} {case.formatted_path} → {response.status_code}: {response.text}"
    if response.status_code >= 400:
        assert len(response.content) < ERROR_BODY_LIMIT
    if response.status_code < 300:
        case.validate_response(response)  # the body matches the documented schema


def oversized(path: tuple, node: dict, size: str) -> object:
    """A body whose array at ``path`` holds one item more than its maxItems, or ten times as many and at least
    500,000 (the attack's 1 MB body), of invalid items (no item of any request array is a number), everything
    else left out: the size alone must be refused, quickly."""
    bound = node["maxItems"]
    value: object = [1] * (bound + 1 if size == "just over" else max(10 * bound, 500_000))
    for step in reversed(path):
        value = [value] if step == "[]" else {step: value}
    return value


@given(case=st.sampled_from([(route, method, path, node) for route, method, path, node in REQUEST_ARRAYS
                             if "maxItems" in node]), size=st.sampled_from(["just over", "far over"]))  # fmt: skip
@settings(max_examples=20, deadline=None, suppress_health_check=list(HealthCheck))
def test_an_array_over_its_bound_is_a_small_quick_4xx(live, case, size):
    url, key = live
    route, method, path, node = case
    started = time.monotonic()
    response = httpx.request(method, f"{url}{route}", json=oversized(path, node, size), headers={"X-API-Key": key},
                             timeout=60)  # fmt: skip
    assert time.monotonic() - started < ANSWER_SECONDS
    assert 400 <= response.status_code < 500, response.text[:500]
    assert len(response.content) < ERROR_BODY_LIMIT
