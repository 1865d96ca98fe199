"""docs/api.md: every curl example, run against a real server, answers the JSON the page shows."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess

import pytest

from roar.db.connect import connect
from roar.db.seed import load_seed_knowledge
from tests.api.conftest import Api, serve
from tests.conftest import REPO

PAGE = (REPO / "docs" / "api.md").read_text()
EXAMPLES = re.findall(r"<!-- example:(\w+) -->\n```sh\n(.*?)\n```\n```json\n(.*?)\n```", PAGE, re.S)


def test_the_page_has_examples():
    assert [name for name, _, _ in EXAMPLES] == [
        "cucumber", "knife", "nothing", "write", "read", "reject", "nokey", "unknown"
    ]  # fmt: skip


@pytest.fixture(scope="module")
def live(pg_server):
    from roar.db import apikeys
    from roar.settings import Settings
    from tests.conftest import create_database, drop_database

    name = create_database(pg_server)
    db = Settings(database_url=pg_server.url(name), data_dir=pg_server.settings.data_dir)
    with connect(db, "client") as conn:
        load_seed_knowledge(conn)
    with connect(db, "owner") as conn:
        key = apikeys.create(conn, "docs")
    for url in serve(db):
        yield Api(url, db, key)
    drop_database(pg_server, name)


def test_curl_examples_answer_as_documented(live):
    """In page order: the write example must come before the read example."""
    assert shutil.which("curl") and shutil.which("jq"), "the examples need curl and jq"
    env = {**os.environ, "ROAR": live.url, "KEY": live.key}
    for name, command, expected in EXAMPLES:
        done = subprocess.run(["bash", "-eo", "pipefail", "-c", command], env=env, capture_output=True, text=True)
        assert done.returncode == 0, (name, done.stderr)
        assert json.loads(done.stdout) == json.loads(expected), name
