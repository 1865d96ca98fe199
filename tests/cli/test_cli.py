"""The command line as a new user meets it: a quick --help with whole summaries, --version, one help per command."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from roar.cli import COMMANDS, app, load_command

runner = CliRunner()
HEAVY = ("numpy", "scipy", "sklearn", "pybullet", "fastapi", "psycopg", "pandas", "matplotlib", "alembic")


def test_roar_help_imports_none_of_the_heavy_libraries():
    """`roar --help` must answer at once: it may not pay for the learners, the database driver or the web stack."""
    script = (
        "import json, sys; sys.argv = ['roar', '--help']\n"
        "from roar.__main__ import main\n"
        "try:\n    main()\nexcept SystemExit:\n    pass\n"
        f"print(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60, check=True)
    assert "Commands" in done.stdout
    assert json.loads(done.stdout.strip().splitlines()[-1]) == []


def test_the_listing_shows_each_commands_whole_summary_its_own_first_sentence():
    listing = " ".join(runner.invoke(app, ["--help"]).output.split("Commands:")[1].split())
    for name, (_, summary) in COMMANDS.items():
        assert load_command(name).get_short_help_str(10_000) == summary, name
        assert f"{name} {summary}" in listing
    assert "…" not in listing and "..." not in listing


@pytest.mark.parametrize("group", ["plan", "db", "db replica", "sim", "apikey"])
def test_no_group_cuts_its_summaries(group):
    done = runner.invoke(app, [*group.split(), "--help"])
    assert done.exit_code == 0, done.output
    listing = done.output.split("Commands:")[1]
    assert listing.strip() and "…" not in listing and "..." not in listing


def test_roar_version():
    from importlib.metadata import version

    done = runner.invoke(app, ["--version"])
    assert done.exit_code == 0 and done.output.strip() == f"roar {version('roar')}"


def test_plan_salad_and_plan_tower_each_have_their_own_options():
    salad = runner.invoke(app, ["plan", "salad", "--help"]).output
    tower = runner.invoke(app, ["plan", "tower", "--help"]).output
    assert "--scene" in salad and "--min-confidence" in salad and "--objects" not in salad
    assert "--objects" in tower and "--execute" in tower and "--scene" not in tower and "--api" not in tower
    assert salad != tower


def test_a_scenario_of_ones_own_takes_the_salads_options():
    done = runner.invoke(app, ["plan", "mine", "--domain", "/nonexistent.pks", "--problem", "/nonexistent.problem"])
    assert done.exit_code == 2 and "no such file: /nonexistent.pks" in " ".join(done.output.split())


def test_an_unknown_command_is_named():
    done = runner.invoke(app, ["nope"])
    assert done.exit_code == 2 and "No such command 'nope'" in done.output
