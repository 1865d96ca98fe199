"""Hostile values anywhere in a request: always a 4xx with a JSON body, never a 5xx (issue 12, item 5).

schemathesis (test_openapi.py) only sends what the schema allows JSON to say;
JSON as parsed in Python can also say NaN, Infinity, 1e400 (infinity again)
and lone surrogates, and a body can arrive chunked without a length. Each
request here is a valid request with one leaf replaced by a hostile value.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator

import httpx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.api.conftest import seeded_api

VALID = {
    "/v1/replacements": {
        "missing": "cucumber",
        "required": [{"action": "cut", "role": None}],
        "candidates": ["banana", "knife"],
        "min_confidence": 0.5,
    },
    "/v1/observations": {
        "observations": [
            {"kind": "action_object", "action": "cut", "role": "with", "object": "knife", "relation": True,
             "confidence": 0.9, "source": "observed"},
            {"kind": "object_feature", "object": "knife", "feature": "length", "value": 0.2, "confidence": 1.0},
            {"kind": "interaction", "action": "stack", "object": "cup", "other_object": "ball",
             "effect": "inserted-in", "confidence": 0.8},
        ]
    },
}  # fmt: skip
HOSTILE = ["NaN", "Infinity", "-Infinity", "1e400", '"\\ud800"', '"x\\udfffy"', '"\\u0000"', "[]", "{}", "true",
           '"' + "a" * 5000 + '"', "-1e-400", "123456789012345678901234567890"]  # fmt: skip


def leaves(value, path=()) -> Iterator[tuple]:
    if isinstance(value, dict):
        for key, item in value.items():
            yield from leaves(item, (*path, key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield from leaves(item, (*path, index))
    else:
        yield path


MARK = "__HOSTILE__"


def with_hostile(body: dict, path: tuple, token: str) -> bytes:
    """The JSON text of ``body`` with the leaf at ``path`` replaced by the raw JSON token ``token``."""
    copy = json.loads(json.dumps(body))
    target = copy
    for step in path[:-1]:
        target = target[step]
    target[path[-1]] = MARK
    return json.dumps(copy).replace(f'"{MARK}"', token).encode()


CASES = [(url, path) for url, body in VALID.items() for path in leaves(body)]


@pytest.fixture(scope="module")
def live(pg_server) -> Iterator[tuple[str, str]]:
    with seeded_api(pg_server) as api:
        yield api.url, api.key


@given(case=st.sampled_from(CASES), token=st.sampled_from(HOSTILE))
@settings(max_examples=120, deadline=None, suppress_health_check=list(HealthCheck))
def test_a_hostile_value_anywhere_is_a_4xx(live, case, token):
    url, key = live
    path, where = case
    body = with_hostile(VALID[path], where, token)
    response = httpx.post(f"{url}{path}", content=body, headers={"X-API-Key": key, "Content-Type": "application/json"},
                          timeout=30)  # fmt: skip
    assert response.status_code < 500, f"{path} {where} = {token} → {response.status_code}: {response.text[:300]}"
    response.json()  # a JSON body, whatever the value


@pytest.mark.parametrize("query", ["min_confidence=nan", "min_confidence=inf", "object=%ED%A0%80", "object=%00",
                                   "limit=1e400", "offset=-1", "offset=100001", "offset=99999999999"])  # fmt: skip
def test_hostile_query_parameters_are_a_4xx(live, query):
    url, _ = live
    response = httpx.get(f"{url}/v1/affordances?{query}", timeout=30)
    assert 400 <= response.status_code < 500, response.text


def test_a_chunked_body_over_the_limit_is_a_413(live):
    url, key = live

    def chunks():
        yield b'{"observations": ['
        for _ in range(17):
            yield b" " * 2**20
        yield b"]}"

    response = httpx.post(f"{url}/v1/observations", content=chunks(), timeout=60,
                          headers={"X-API-Key": key, "Content-Type": "application/json"})  # fmt: skip
    assert response.status_code == 413, response.text
    assert "larger than" in response.json()["detail"]


def test_a_long_input_is_not_echoed_whole(live):
    url, _ = live
    response = httpx.post(f"{url}/v1/replacements", json={"missing": "x" * 5000}, timeout=30)
    assert response.status_code == 422
    echoed = response.json()["detail"][0]["input"]
    assert len(echoed) < 300 and echoed.endswith("(5000 characters)")


@pytest.mark.parametrize("path, body", [
    ("/v1/categories", {"facts": [{"object": "\ufdfa" * 200, "category": "x"}]}),
    ("/v1/observations", {"observations": [{"kind": "action_object", "action": "cut", "object": "\ufdfa" * 20,
                                             "relation": True}]}),
])  # fmt: skip
def test_a_name_that_grows_past_the_limit_as_stored_is_a_422(live, path, body):
    """The 200-character bound is on the name as the database stores it (NFKC): U+FDFA is 18 characters there."""
    url, key = live
    response = httpx.post(f"{url}{path}", json=body, headers={"X-API-Key": key}, timeout=30)
    assert response.status_code == 422, response.text
    assert "characters as ROAR stores names" in response.text and len(response.content) < 5000


def test_a_confidence_too_small_for_the_database_is_a_422_naming_its_row(live):
    url, key = live
    body = {"observations": [{"kind": "action_object", "action": "cut", "object": "tiny", "relation": True,
                              "confidence": 5e-324}]}  # fmt: skip
    response = httpx.post(f"{url}/v1/observations", json=body, headers={"X-API-Key": key}, timeout=30)
    assert response.status_code == 422, response.text
    [problem] = response.json()["detail"]
    assert problem["loc"][:3] == ["body", "observations", 0] and "too small to store" in problem["msg"], problem


def test_a_body_that_does_not_arrive_in_time_is_a_408(db):
    import socket

    from roar.api.serve import serving

    with serving(db.model_copy(update={"api_body_timeout": 1.0})) as url:
        host, port = url.removeprefix("http://").split(":")
        with socket.create_connection((host, int(port)), timeout=10) as slow:
            slow.sendall(b"POST /v1/replacements HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                         b"Content-Length: 100\r\n\r\n{\"missing\"")  # fmt: skip
            answer = slow.recv(4096).decode()
    assert answer.startswith("HTTP/1.1 408") and "did not arrive within 1 s" in answer


def test_concurrent_writes_of_the_same_cells_all_succeed(live):
    """Batches over the same cells in opposite orders: the merge locks rows in key order, so no deadlock."""
    from concurrent.futures import ThreadPoolExecutor

    url, key = live
    cells = [{"kind": "action_object", "action": "cut", "object": f"thing-{i}", "relation": i % 2 == 0}
             for i in range(60)]  # fmt: skip

    def post(turn: int) -> int:
        rows = cells if turn % 2 else cells[::-1]
        body = {"observations": [{**row, "relation": not row["relation"]} if turn % 3 else row for row in rows]}
        return httpx.post(f"{url}/v1/observations", json=body, headers={"X-API-Key": key}, timeout=60).status_code

    with ThreadPoolExecutor(6) as pool:
        codes = list(pool.map(post, range(36)))
    assert codes == [201] * 36


ERROR_BODY_LIMIT = 64 * 1024  # bytes
ANSWER_SECONDS = 10.0  # generous on a loaded 2-core machine: the attacks below took 30 s and 58 s


@pytest.mark.parametrize(
    ("path", "body", "keyed"),
    [
        # issue 23: a 1 MB body, no key needed; 422 after 30 s with a 75.9 MB body
        ("/v1/replacements", {"missing": "cucumber", "required": [1] * 500_000}, False),
        ("/v1/replacements", {"missing": "cucumber", "candidates": [1] * 500_000}, False),
        # issue 23: with a key, 1 M invalid items took 58 s and answered 156 MB
        ("/v1/observations", {"observations": [{}] * 1_000_000}, True),
        # as many rows as allowed, every one of them invalid (three problems each)
        ("/v1/observations", {"observations": [{"kind": "action_object", "action": 1}] * 100_000}, True),
    ],
)
def test_a_huge_invalid_array_answers_briefly_and_does_not_freeze_the_server(live, path, body, keyed):
    """The request is refused with the first problems and their count, and /v1/health answers meanwhile."""
    from concurrent.futures import ThreadPoolExecutor

    url, key = live
    content = json.dumps(body).encode()
    headers = {"Content-Type": "application/json", **({"X-API-Key": key} if keyed else {})}
    with ThreadPoolExecutor(1) as pool, httpx.Client(base_url=url, timeout=60) as client:
        started = time.monotonic()
        attack = pool.submit(client.post, path, content=content, headers=headers)
        health = []
        while not attack.done():
            asked = time.monotonic()
            assert client.get("/v1/health").status_code == 200
            health.append(time.monotonic() - asked)
        response = attack.result()
        took = time.monotonic() - started
    assert response.status_code == 422, response.text[:500]
    assert len(response.content) < ERROR_BODY_LIMIT
    answer = response.json()
    assert 1 <= len(answer["detail"]) <= 20 and answer["error_count"] >= len(answer["detail"])
    assert took < ANSWER_SECONDS and max(health, default=0.0) < ANSWER_SECONDS / 2, (took, health)


def read_until_closed(sock, deadline: float = 30.0) -> bytes:
    """Everything the server sends until it closes the connection (a timeout here fails the test)."""
    sock.settimeout(deadline)
    received = b""
    while chunk := sock.recv(65536):
        received += chunk
    return received


def test_a_request_whose_headers_do_not_arrive_in_time_is_closed(db):
    """Issue 23: 2,000 connections that sent a request line and one header were all open 120 s later."""
    import socket

    from roar.api.serve import serving

    with serving(db.model_copy(update={"api_header_timeout": 1.0})) as url:
        host, port = url.removeprefix("http://").split(":")
        slow = [socket.create_connection((host, int(port)), timeout=10) for _ in range(200)]
        for sock in slow[:100]:
            sock.sendall(b"GET /v1/health HTTP/1.1\r\nHost: x\r\n")  # and never the blank line
        # the other 100 send nothing at all; a keep-alive client's second request stalls the same way
        with socket.create_connection((host, int(port)), timeout=10) as kept:
            kept.sendall(b"GET /v1/health HTTP/1.1\r\nHost: x\r\n\r\n")
            first = kept.recv(65536)
            assert first.startswith(b"HTTP/1.1 200"), first
            kept.sendall(b"GET /v1/health HTTP/1.1\r\nHo")
            assert b"408 Request Timeout" in read_until_closed(kept)
        answers = [read_until_closed(sock) for sock in slow]
        for sock in slow:
            sock.close()
        assert all(a.startswith(b"HTTP/1.1 408") and b"did not arrive within 1 s" in a for a in answers)
        assert httpx.get(f"{url}/v1/health", timeout=10).status_code == 200  # and the server serves on


def test_connections_over_the_bound_are_refused_with_a_503(db):
    import socket

    from roar.api.serve import serving

    with serving(db.model_copy(update={"api_max_connections": 5, "api_header_timeout": 60.0})) as url:
        host, port = url.removeprefix("http://").split(":")
        held = [socket.create_connection((host, int(port)), timeout=10) for _ in range(5)]
        with socket.create_connection((host, int(port)), timeout=10) as extra:
            refused = read_until_closed(extra)
        assert refused.startswith(b"HTTP/1.1 503") and b"more than 5 connections are open" in refused
        held.pop().close()
        with httpx.Client(timeout=10) as client:

            def served() -> bool:
                try:
                    return client.get(f"{url}/v1/health").status_code == 200
                except httpx.RemoteProtocolError:  # the server had not seen the close yet
                    return False

            from tests.worker.test_worker import wait_until

            wait_until(served, timeout=10)
        for sock in held:
            sock.close()


def test_a_read_that_runs_past_the_statement_timeout_is_a_422_saying_how_to_narrow_it(db):
    """No query parameter makes a read run unbounded: past ROAR_API_STATEMENT_TIMEOUT the database cancels it."""
    from starlette.testclient import TestClient

    from roar.api.app import create_app
    from roar.db.connect import connect
    from roar.seeding import load_shipped_knowledge

    with connect(db, "client") as conn:
        load_shipped_knowledge(conn)
    with TestClient(create_app(db.model_copy(update={"api_statement_timeout": 0.001}))) as client:
        answer = client.get("/v1/affordances?min_confidence=0.99&limit=5")
    assert answer.status_code == 422, answer.text
    assert "ran longer than 0.001 s (ROAR_API_STATEMENT_TIMEOUT): narrow it" in answer.json()["detail"]
