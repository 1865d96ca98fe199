"""`roar demo` end to end: its output tells the whole story, and its figures are written."""

from __future__ import annotations

from typer.testing import CliRunner

from roar.cli import app
from roar.cli import common as clitools

runner = CliRunner()


def test_demo_runs_and_shows_the_banana_replacing_the_cucumber(db, env_for, tmp_path, monkeypatch):
    env_for(db)
    monkeypatch.setattr(clitools.out, "width", 200)  # a terminal wide enough that table cells do not wrap
    result = runner.invoke(app, ["demo", "--out", str(tmp_path), "--workers", "1"])
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    assert "learning loop:" in text and "every table fresh" in text
    assert "cells that were NULL, filled" in text and "rollable (wide table)" in text
    assert "untried stack pairs predicted" in text and "the most common tried effect" in text
    assert "the lowest held-out log loss" in text and "always the most common observed value" in text
    assert "learning_curve.png, active learning against random choice of the next pairs: active >= random at" in text
    assert "cucumber is missing; it must afford PPobj, cutObj, dropObj" in text
    assert "ROAR: banana replaces it" in text
    assert "cut(banana,knife,board)" in text
    assert "executed 5 steps: every precondition held, goal reached" in text
    assert "roar db psql" in text and "roar api" in text
    assert "stir(bowl,spoon)" in text  # Figure 3.7's last step, also after learning
    assert "the lowest tower of cup-large, bowl-medium, box-small, plate-small on ROAR's stack effects" in text
    assert "step 4:" in text and "tower: 4 of 4 objects" in text and "written back" in text
    for figure in ("relation_matrix.png", "learning_curve.png", "simulator.png", "tower.png"):
        assert (tmp_path / figure).stat().st_size > 10_000, figure
    again = runner.invoke(app, ["demo", "--out", str(tmp_path), "--workers", "1"])  # re-running is fine
    assert again.exit_code == 0, again.output
