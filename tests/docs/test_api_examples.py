"""docs/api.md: every curl example, run against a real server, answers the JSON the page shows."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess

import pytest

from tests.api.conftest import seeded_api
from tests.conftest import REPO

PAGE = (REPO / "docs" / "api.md").read_text()
EXAMPLES = re.findall(r"<!-- example:(\w+) -->\n```sh\n(.*?)\n```\n```json\n(.*?)\n```", PAGE, re.S)


def test_the_page_has_examples():
    assert [name for name, _, _ in EXAMPLES] == [
        "cucumber", "knife", "nothing", "write", "read", "reject", "nokey", "unknown"
    ]  # fmt: skip


@pytest.fixture(scope="module")
def live(pg_server):
    with seeded_api(pg_server) as api:
        yield api


def test_curl_examples_answer_as_documented(live):
    """In page order: the write example must come before the read example."""
    assert shutil.which("curl") and shutil.which("jq"), "the examples need curl and jq"
    env = {**os.environ, "ROAR": live.url, "KEY": live.key}
    for name, command, expected in EXAMPLES:
        done = subprocess.run(["bash", "-eo", "pipefail", "-c", command], env=env, capture_output=True, text=True)
        assert done.returncode == 0, (name, done.stderr)
        assert json.loads(done.stdout) == json.loads(expected), name
