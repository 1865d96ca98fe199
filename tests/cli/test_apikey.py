"""`roar apikey create / list / revoke`: the secret shown once, never listed, and a key revoked by id or whole."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from roar.cli import app
from roar.db import apikeys
from roar.db.connect import connect

runner = CliRunner()


def created(name: str) -> str:
    result = runner.invoke(app, ["apikey", "create", "--name", name])
    assert result.exit_code == 0, result.output
    return result.output.strip().splitlines()[-1]  # the key is the last line, for `KEY=$(roar apikey create ...)`


@pytest.mark.parametrize("given", ["id", "whole key", "roar_id"])
def test_a_key_is_revoked_by_its_id_or_by_the_whole_key(db, env_for, given):
    env_for(db)
    key = created("robot")
    key_id = apikeys.KEY_PATTERN.match(key).group(1)
    listed = runner.invoke(app, ["apikey", "list"])
    assert key_id in listed.output and key.split("_")[-1] not in listed.output  # the secret is never listed
    argument = {"id": key_id, "whole key": key, "roar_id": f"roar_{key_id}"}[given]
    revoked = runner.invoke(app, ["apikey", "revoke", argument])
    assert revoked.exit_code == 0 and f"revoked {key_id}" in revoked.output
    assert key.split("_")[-1] not in revoked.output
    with connect(db, "owner") as conn:
        assert [k.revoked_at is not None for k in apikeys.list_keys(conn)] == [True]
    again = runner.invoke(app, ["apikey", "revoke", argument])
    assert again.exit_code == 2 and f"no live key with id '{key_id}'" in again.output
