"""`roar models`: every candidate's cross-validated figures per run, the chosen one marked, and --plot."""

from __future__ import annotations

from typer.testing import CliRunner

from roar.cli import app
from roar.cli import common as clitools

runner = CliRunner()


def test_roar_models_shows_the_candidates_and_the_chosen_one(db, env_for, tmp_path, monkeypatch):
    env_for(db)
    monkeypatch.setattr(clitools.out, "width", 200)
    assert runner.invoke(app, ["seed"]).exit_code == 0
    assert runner.invoke(app, ["worker", "--once"]).exit_code == 0
    plot = tmp_path / "reliability.png"
    result = runner.invoke(app, ["models", "--table", "action_object", "--plot", str(plot)])
    assert result.exit_code == 0, result.output
    assert "roar.action_object: finished" in result.output and "◀ chosen" in result.output
    for name in ("marginal", "factorization", "accuracy", "log loss", "ECE"):
        assert name in result.output
    assert plot.stat().st_size > 5_000
    unknown = runner.invoke(app, ["models", "--table", "nope"])
    assert unknown.exit_code == 2 and "ROAR does not learn nope" in unknown.output
