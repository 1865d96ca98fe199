"""`roar plan NAME`: a shipped scenario's name, never a path out of the planner's data (issue 23, defect 11)."""

from __future__ import annotations

import os
import shutil

from typer.testing import CliRunner

from roar.cli import app
from roar.seeding import SCENARIOS

runner = CliRunner()


def test_a_scenario_name_cannot_read_files_outside_the_planners_data(tmp_path):
    """`roar plan ../../x` read x.pks and x.problem wherever ../../ led; a valid pair there was planned."""
    shutil.copy(SCENARIOS / "salad.pks", tmp_path / "x.pks")
    shutil.copy(SCENARIOS / "salad.problem", tmp_path / "x.problem")
    outside = os.path.relpath(tmp_path / "x", SCENARIOS)
    assert outside.startswith("..")
    result = runner.invoke(app, ["plan", outside, "--offline"])
    assert result.exit_code == 2, result.output
    assert "unknown scenario" in result.output and "salad" in result.output and "plan for" not in result.output
    # the same files, named as files, are a scenario of the user's own
    given = runner.invoke(app, ["plan", "mine", "--offline", "--domain", str(tmp_path / "x.pks"),
                                "--problem", str(tmp_path / "x.problem")])  # fmt: skip
    assert given.exit_code == 0 and "plan for" in given.output, given.output


def test_the_shipped_scenario_plans_by_its_name():
    result = runner.invoke(app, ["plan", "salad", "--offline"])
    assert result.exit_code == 0 and "plan for" in result.output, result.output
