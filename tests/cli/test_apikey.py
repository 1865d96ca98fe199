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


def test_a_mistyped_key_is_never_echoed_and_a_foreign_secret_revokes_nothing(db, env_for):
    env_for(db)
    mine, other = created("mine"), created("other")
    secret = mine.split("_", 2)[2]
    for typo in (mine + "x", mine[:-1], f'"{mine}"', f"X-API-Key: {mine}"):
        refused = runner.invoke(app, ["apikey", "revoke", typo])
        assert refused.exit_code == 2 and secret not in refused.output and secret[:10] not in refused.output
    other_id = apikeys.KEY_PATTERN.match(other).group(1)
    forged = runner.invoke(app, ["apikey", "revoke", f"roar_{other_id}_{secret}"])
    assert forged.exit_code == 2 and "with that secret" in forged.output
    with connect(db, "owner") as conn:
        assert all(k.revoked_at is None for k in apikeys.list_keys(conn))
