"""The documented path from an empty database: `roar seed`, then `roar plan salad` (with and without a scene).

Nothing but what `roar seed` ships is loaded, `roar worker --once` is run
where the docs run it, and no `roar api` is started: replacements are ranked
in-process by the same service as POST /v1/replacements.
"""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from roar.api.serve import free_port
from roar.cli import app
from tests.planning.test_planner import FIGURE_3_7

runner = CliRunner()
SCENE = "banana,knife,board,bowl,spoon,hand,table,jar,sand"


def plan_lines(output: str) -> list[str]:
    return [line.strip() for line in output.splitlines() if line.startswith("  ") and "(" in line]


@pytest.fixture
def seeded(db, env_for, monkeypatch):
    env_for(db)
    monkeypatch.setenv("ROAR_API_PORT", str(free_port()))  # nothing listens there
    seeded = runner.invoke(app, ["seed"])
    assert seeded.exit_code == 0, seeded.output
    return db


@pytest.mark.parametrize("learn_first", [False, True], ids=["seed", "seed+worker"])
def test_seed_then_plan_salad_prints_figure_3_7(seeded, learn_first):
    if learn_first:
        assert runner.invoke(app, ["worker", "--once"]).exit_code == 0
    result = runner.invoke(app, ["plan", "salad"])
    assert result.exit_code == 0, result.output
    assert plan_lines(result.output) == FIGURE_3_7


@pytest.mark.parametrize("learn_first", [False, True], ids=["seed", "seed+worker"])
def test_seed_then_plan_with_a_scene_replaces_the_cucumber_in_process(seeded, learn_first, monkeypatch):
    import roar.api.serve

    def no_server(*args, **kwargs):
        raise AssertionError("roar plan started an HTTP server to ask its own database")

    monkeypatch.setattr(roar.api.serve, "serving", no_server)
    if learn_first:
        assert runner.invoke(app, ["worker", "--once"]).exit_code == 0
    result = runner.invoke(app, ["plan", "salad", "--scene", SCENE])
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    assert "cucumber is missing; it must afford PPobj, cutObj, dropObj" in text
    assert "ROAR: banana replaces it" in text
    assert "executed 5 steps: every precondition held, goal reached" in text


def test_an_explicit_api_that_does_not_answer_is_still_an_error(seeded):
    dead = f"http://127.0.0.1:{free_port()}"
    result = runner.invoke(app, ["plan", "salad", "--scene", SCENE, "--api", dead])
    assert result.exit_code == 1
    assert f"cannot reach the ROAR API at {dead}" in " ".join(result.output.split())


@pytest.mark.slow
def test_on_a_fresh_machine_roar_seed_then_roar_plan_salad_needs_nothing_else(server_dir):
    """No `roar migrate`, no running server: the embedded database is started and migrated on demand."""
    import os
    import subprocess
    import sys

    from roar.db import embedded
    from roar.settings import Settings

    data = server_dir
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROAR_", "PGSERVER_"))}
    env["ROAR_DATA_DIR"] = str(data)
    try:
        for command in (["seed"], ["plan", "salad"]):
            done = subprocess.run([sys.executable, "-m", "roar", *command], env=env, capture_output=True, text=True,
                                  timeout=300)  # fmt: skip
            assert done.returncode == 0, done.stderr
        assert plan_lines(done.stdout) == FIGURE_3_7
    finally:
        embedded.stop(Settings(data_dir=data, database_url=None))


def test_an_api_named_with_api_that_serves_another_database_is_used_with_a_warning(seeded, pg_server):
    from roar.api.serve import serving
    from roar.settings import Settings
    from tests.conftest import create_database, drop_database

    other = create_database(pg_server)  # migrated, but knows nothing of the salad
    try:
        with serving(Settings(database_url=pg_server.url(other), data_dir=pg_server.settings.data_dir)) as url:
            warned = runner.invoke(app, ["plan", "salad", "--scene", SCENE, "--api", url])
    finally:
        drop_database(pg_server, other)
    text = " ".join(warned.output.split())
    assert "warning: the API at" in text and "serves another database" in text
    assert warned.exit_code == 1 and "nothing in the scene can replace cucumber" in text  # it knows nothing


def test_a_misspelt_scene_object_gets_a_did_you_mean(seeded):
    """With WordNet or without it (then it cannot tell a typo from a new word, and only notes the spelling)."""
    result = runner.invoke(app, ["plan", "salad", "--scene", SCENE.replace("banana", "bananna")])
    text = " ".join(result.output.split())
    assert "'bananna' in --scene" in text and "did you mean banana?" in text, text


def test_an_unknown_scene_object_gets_a_did_you_mean_from_the_taxonomy_and_the_spelling(seeded, wordnet_cache):
    """A courgette is WordNet's zucchini, which the seed knows: a note, and the plan goes on. 'bananna' is spelled
    like banana and is no English noun: a typo, refused at once (not advice to import its WordNet categories)."""
    result = runner.invoke(app, ["plan", "salad", "--scene", "courgette,bananna,knife,board,bowl"])
    text = " ".join(result.output.split())
    assert "ROAR knows nothing of 'courgette' in --scene; did you mean zucchini?" in text, text
    assert result.exit_code == 1, text
    assert ("unknown object 'bananna' in --scene: did you mean banana? (neither ROAR nor WordNet knows the word)"
            in text), text  # fmt: skip
